//! NPC traffic: cars that follow lanes through junctions with the
//! Intelligent Driver Model (Treiber 2000) and a junction yield rule.
//!
//! Longitudinal control: `a = a_max [1 − (v/v0)^δ − (d*/d)²]` with
//! `d* = d0 + T v + v Δv / (2 √(a_max b))`, where the leader is the nearest car
//! (NPC or ego) in a corridor along the car's planned lanes. Yield rule: a
//! car reserves the junction connector it will drive (its path through a T
//! or 4-way junction) when it is within braking distance of the entry. It
//! may do so only if no conflicting connector (one whose path comes within
//! [`CONFLICT_DISTANCE`](super::town::CONFLICT_DISTANCE) of its own, see [`Town::conflicts`]) is reserved,
//! and no car that has waited longer wants a conflicting one (first come,
//! first served); otherwise it stops at the entry line and waits. Cars from
//! the same incoming lane never conflict (they follow each other), so
//! platoons and non-crossing movements share a junction. Claims are
//! processed in a fixed order (ego first, then NPCs by index), so traffic is
//! deterministic. The ego claims on the same rule whoever drives it, so NPCs
//! also yield to a learner; a car inside a junction area without a
//! reservation reserves every connector of the junction.
//! Cars also stop 1 m before a crossing that a walker blocks
//! ([`Pedestrians::blocked_on`]).

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::geometry::{wrap_angle, Vec2};
use super::pedestrian::Pedestrians;
use super::town::{LaneId, LaneKind, Town};
use super::town::{CROSSING_HALF_WIDTH, LANE_BOX_EXTEND, LANE_BOX_LATERAL};
use crate::rng::UailRng;

/// Intelligent Driver Model and NPC behaviour parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IdmParams {
    /// Maximum acceleration `a` (m/s²).
    pub accel: f64,
    /// Comfortable deceleration `b` (m/s²).
    pub decel: f64,
    /// Minimum gap `d0` between bumpers (m).
    pub min_gap: f64,
    /// Time headway `T` (s).
    pub headway: f64,
    /// Exponent `δ`.
    pub delta: f64,
    /// Lowest and highest desired speed, drawn per car (m/s).
    pub speed_range: (f64, f64),
    /// Lateral acceleration allowed in turns (m/s²); sets turn speeds.
    pub lateral_accel: f64,
}

impl Default for IdmParams {
    fn default() -> Self {
        IdmParams {
            accel: 2.0,
            decel: 3.0,
            min_gap: 3.0,
            headway: 1.2,
            delta: 4.0,
            speed_range: (6.0, 8.5),
            lateral_accel: 2.0,
        }
    }
}

/// One NPC car.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Npc {
    /// Current lane.
    pub lane: LaneId,
    /// Metres along it.
    pub s: f64,
    /// Speed (m/s).
    pub speed: f64,
    /// Desired speed (m/s).
    pub v0: f64,
    /// The next two lanes it will take.
    pub plan: [LaneId; 2],
    /// Centre position.
    pub pos: Vec2,
    /// Heading.
    pub heading: f64,
    /// The junction connector it has reserved, if any.
    pub holds: Option<LaneId>,
}

/// All NPCs of an episode plus the junction reservations.
#[derive(Debug, Clone, PartialEq)]
pub struct Traffic {
    /// The cars.
    pub cars: Vec<Npc>,
    /// Per lane (connectors only): the cars that reserved it; bit 0 = ego,
    /// bit `i + 1` = NPC `i`.
    pub held: Vec<u64>,
    /// Per node: cars waiting at the entry because they could not reserve.
    pub waiting: Vec<u64>,
    /// Per lane: connectors NPCs must not reserve because they come within
    /// [`EGO_CONFLICT_DISTANCE`](super::town::EGO_CONFLICT_DISTANCE) of the
    /// ego's reserved path.
    pub ego_zone: Vec<bool>,
    /// Per car bit: the connector it waits for.
    wants: Vec<LaneId>,
    /// Per car bit: the step at which it started waiting.
    since: Vec<u64>,
    /// Steps since the spawn.
    clock: u64,
    accel: Vec<f64>,
    /// Per car: its heading's bits and unit vector, reused while the heading
    /// stays the same (on a straight lane it does), to skip a `sin_cos`.
    forward: Vec<(u64, Vec2)>,
    /// The cars' positions at the start of the step, one slice per
    /// coordinate, for the leader search's distance test.
    xs: Vec<f64>,
    ys: Vec<f64>,
    /// Cars (claim bits) held at their junction's entry by a light: they
    /// keep their place in the queue but yield to nobody until it turns.
    at_red: u64,
}

/// Most NPCs an episode can have (one bit each in a junction claim mask).
pub const MAX_NPCS: usize = 62;

/// How far (metres, straight line) a leader may be from the car.
const LEADER_RANGE: f64 = 45.0;
/// How far past a path lane's ends (metres) a leader may be.
const LEADER_EXTEND: f64 = 0.5;
/// How far across a path lane an NPC leader (`.0`) or the ego (`.1`) may be.
const LEADER_LATERAL: (f64, f64) = (2.2, 2.6);
// The leader search skips `Segment::local` outside the town's lane boxes,
// which must hold the whole search corridor for that to be exact.
const _: () = assert!(
    LEADER_EXTEND <= LANE_BOX_EXTEND
        && LEADER_LATERAL.0 <= LANE_BOX_LATERAL
        && LEADER_LATERAL.1 <= LANE_BOX_LATERAL
);

/// Car body length and width used for NPCs (same as the ego's default).
pub const CAR_LENGTH: f64 = 4.5;
/// Car body width.
pub const CAR_WIDTH: f64 = 2.0;

/// The ego as NPCs see it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoView {
    /// Centre position.
    pub pos: Vec2,
    /// Heading.
    pub heading: f64,
    /// Speed.
    pub speed: f64,
}

/// Distance at which a car going at `v` claims a junction (braking at 2.5
/// m/s² plus 6 m).
pub fn claim_distance(v: f64) -> f64 {
    v * v / 5.0 + 6.0
}

impl Traffic {
    /// No cars.
    pub fn empty(town: &Town) -> Self {
        Traffic {
            cars: Vec::new(),
            held: vec![0; town.lanes.len()],
            ego_zone: vec![false; town.lanes.len()],
            waiting: vec![0; town.nodes.len()],
            wants: vec![usize::MAX; MAX_NPCS + 1],
            since: vec![0; MAX_NPCS + 1],
            clock: 0,
            accel: Vec::new(),
            forward: Vec::new(),
            xs: Vec::new(),
            ys: Vec::new(),
            at_red: 0,
        }
    }

    /// Spawns `count` cars on road lanes, at least 12 m from each other and
    /// 15 m from `keep_clear` (the ego's start), drawing everything from `rng`.
    pub fn spawn(
        town: &Town,
        count: usize,
        params: &IdmParams,
        keep_clear: Vec2,
        rng: &mut UailRng,
    ) -> Self {
        let mut traffic = Traffic::empty(town);
        let road_lanes: Vec<LaneId> = (0..town.lanes.len())
            .filter(|&l| matches!(town.lanes[l].kind, LaneKind::Road { .. }))
            .collect();
        let mut tries = 0;
        while traffic.cars.len() < count.min(MAX_NPCS) && tries < 200 * count.max(1) {
            tries += 1;
            let lane = road_lanes[rng.random_range(0..road_lanes.len())];
            let len = town.lanes[lane].length();
            let s = rng.random_range(3.0..(len - 3.0).max(3.5));
            let pos = town.lanes[lane].seg.position(s, 0.0);
            if (pos - keep_clear).norm() < 15.0
                || traffic.cars.iter().any(|c| (c.pos - pos).norm() < 12.0)
            {
                continue;
            }
            let v0 = rng.random_range(params.speed_range.0..=params.speed_range.1);
            let first = pick(town, lane, rng);
            let second = pick(town, first, rng);
            traffic.cars.push(Npc {
                lane,
                s,
                speed: 0.5 * v0,
                v0,
                plan: [first, second],
                pos,
                heading: town.lanes[lane].seg.heading(s),
                holds: None,
            });
        }
        traffic.accel = vec![0.0; traffic.cars.len()];
        traffic
    }

    /// Whether `bit`'s owner may reserve connector `c`: no conflicting
    /// connector is reserved by another car, and no car that has waited
    /// longer at the junction wants a conflicting one. For the ego
    /// (`bit == 1`) the wider [`Town::near`] sets count as conflicts.
    pub fn can_claim(&self, town: &Town, c: LaneId, bit: u64) -> bool {
        let ego = bit == 1;
        let set = if ego {
            &town.near[c]
        } else {
            &town.conflicts[c]
        };
        if !ego && self.ego_zone[c] {
            return false;
        }
        if set.iter().any(|&d| self.held[d] & !bit != 0) {
            return false;
        }
        let LaneKind::Connector { node, .. } = town.lanes[c].kind else {
            return true;
        };
        let me = bit.trailing_zeros() as usize;
        let mine = if self.waiting[node] & bit != 0 {
            (self.since[me], me)
        } else {
            (self.clock + 1, me)
        };
        let mut w = self.waiting[node] & !bit & !self.at_red;
        while w != 0 {
            let k = w.trailing_zeros() as usize;
            let theirs = if k == 0 {
                &town.near[self.wants[k]]
            } else {
                &town.conflicts[self.wants[k]]
            };
            if (self.since[k], k) < mine && (set.contains(&self.wants[k]) || theirs.contains(&c)) {
                return false;
            }
            w &= w - 1;
        }
        true
    }

    /// Whether the lane after a junction has room for car `me` to leave
    /// the junction (no slow car in its first stretch). Only where lights
    /// run: their queues would otherwise spill back into the junction and
    /// stall a car in it; without lights the check is skipped (the
    /// simulator of before the lights, unchanged).
    fn exit_clear(&self, town: &Town, exit: LaneId, me: usize) -> bool {
        if town.lights.is_empty() {
            return true;
        }
        !self.cars.iter().enumerate().any(|(k, c)| {
            k != me && c.lane == exit && c.s < 2.0 * CAR_LENGTH + 8.0 && c.speed < 3.0
        })
    }

    /// Reserves connector `c` for `bit` (for the ego, also its zone).
    pub fn claim(&mut self, town: &Town, c: LaneId, bit: u64) {
        self.held[c] |= bit;
        if bit == 1 {
            for &d in &town.near[c] {
                self.ego_zone[d] = true;
            }
        }
        if let LaneKind::Connector { node, .. } = town.lanes[c].kind {
            self.waiting[node] &= !bit;
        }
    }

    /// Reserves every connector of junction `node` (a car inside it unannounced).
    pub fn claim_all(&mut self, town: &Town, node: usize, bit: u64) {
        for &c in &town.node_connectors[node] {
            self.held[c] |= bit;
            if bit == 1 {
                self.ego_zone[c] = true;
            }
        }
        self.waiting[node] &= !bit;
    }

    /// Marks `bit` as waiting for connector `c` (or, with `None`, waiting
    /// nowhere); a car keeps its place in the queue while it keeps waiting.
    pub fn set_waiting(&mut self, town: &Town, bit: u64, c: Option<LaneId>) {
        let k = bit.trailing_zeros() as usize;
        let node = c.and_then(|c| match town.lanes[c].kind {
            LaneKind::Connector { node, .. } => Some(node),
            _ => None,
        });
        for (n, w) in self.waiting.iter_mut().enumerate() {
            if Some(n) == node {
                if *w & bit == 0 || self.wants[k] != c.unwrap_or(usize::MAX) {
                    self.since[k] = self.clock;
                }
                *w |= bit;
            } else {
                *w &= !bit;
            }
        }
        if let Some(c) = c {
            self.wants[k] = c;
        }
    }

    /// Removes `bit` from every reservation at junction `node`.
    pub fn release_node(&mut self, town: &Town, node: usize, bit: u64) {
        for &c in &town.node_connectors[node] {
            self.held[c] &= !bit;
            if bit == 1 {
                self.ego_zone[c] = false;
            }
        }
    }

    /// Resizes internal buffers after cars were added by hand.
    pub fn reset_buffers(&mut self) {
        self.accel.resize(self.cars.len(), 0.0);
    }

    /// Advances all NPCs by `dt` seconds around the ego; they stop before
    /// crossings that walkers block (`peds`).
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        town: &Town,
        params: &IdmParams,
        ego: EgoView,
        peds: &Pedestrians,
        dt: f64,
        time_s: f64,
        rng: &mut UailRng,
    ) {
        let n = self.cars.len();
        self.accel.resize(n, 0.0);
        self.clock += 1;
        // 0. Cars stopped for a light at the head of their queue wait there:
        // they keep their arrival time (first come, first served when it
        // turns green) without blocking the green cross traffic meanwhile.
        for i in 0..n {
            let car = self.cars[i];
            let bit = 1u64 << (i + 1);
            self.at_red &= !bit;
            if car.holds.is_some() {
                continue;
            }
            if let Some((conn, dist)) = approaching_junction(town, &car) {
                if dist > 0.0 && town.stops_for_light(conn, time_s, dist, car.speed) {
                    self.at_red |= bit;
                    let queue_head = dist <= claim_distance(car.speed);
                    self.set_waiting(town, bit, queue_head.then_some(conn));
                }
            }
        }
        // 1. Junction reservations, in index order.
        for i in 0..n {
            let car = self.cars[i];
            let bit = 1u64 << (i + 1);
            if let Some(held) = car.holds {
                // A car that must stop for its light before entering, and
                // surely can (at its comfortable deceleration), gives its
                // reservation back (it would block the cross traffic's green).
                if let Some((conn, dist)) = approaching_junction(town, &car) {
                    let can_stop = dist > car.speed * car.speed / (2.0 * params.decel) + 1.0;
                    if conn == held
                        && can_stop
                        && town.stops_for_light(conn, time_s, dist, car.speed)
                    {
                        self.held[conn] &= !bit;
                        self.cars[i].holds = None;
                        self.set_waiting(town, bit, None);
                    }
                }
                continue;
            }
            if let Some((conn, dist)) = approaching_junction(town, &car) {
                if self.at_red & bit != 0 {
                    // Waiting for the light (step 0).
                } else if dist <= claim_distance(car.speed) {
                    if self.can_claim(town, conn, bit) && self.exit_clear(town, car.plan[1], i) {
                        self.claim(town, conn, bit);
                        self.cars[i].holds = Some(conn);
                    } else {
                        self.set_waiting(town, bit, Some(conn));
                    }
                }
            } else if let LaneKind::Connector { node, .. } = town.lanes[car.lane].kind {
                // Inside a junction without a reservation (spawned there): take it.
                if town.nodes[node].is_junction() {
                    self.claim(town, car.lane, bit);
                    self.cars[i].holds = Some(car.lane);
                }
            }
        }
        // 2. Accelerations from the state at the start of the step.
        self.xs.clear();
        self.xs.extend(self.cars.iter().map(|c| c.pos.x));
        self.ys.clear();
        self.ys.extend(self.cars.iter().map(|c| c.pos.y));
        self.forward
            .resize(n, (f64::NAN.to_bits(), Vec2::new(0.0, 0.0)));
        for (cached, car) in self.forward.iter_mut().zip(&self.cars) {
            if cached.0 != car.heading.to_bits() {
                *cached = (car.heading.to_bits(), Vec2::from_heading(car.heading));
            }
        }
        for i in 0..n {
            self.accel[i] = self.idm_accel(town, params, i, ego, peds, time_s);
        }
        // 3. Integration along lanes.
        for i in 0..n {
            let bit = 1u64 << (i + 1);
            let car = &mut self.cars[i];
            let v1 = (car.speed + self.accel[i] * dt).max(0.0);
            car.s += 0.5 * (car.speed + v1) * dt;
            car.speed = v1;
            while car.s > town.lanes[car.lane].length() {
                car.s -= town.lanes[car.lane].length();
                car.lane = car.plan[0];
                car.plan[0] = car.plan[1];
                car.plan[1] = pick(town, car.plan[0], rng);
            }
            if let Some(conn) = car.holds {
                // Released once the whole body has left the junction area.
                let approach = match town.lanes[conn].kind {
                    LaneKind::Connector { from, .. } => from,
                    _ => conn,
                };
                if car.lane != conn && car.lane != approach && car.s > 0.5 * CAR_LENGTH + 1.0 {
                    self.held[conn] &= !bit;
                    car.holds = None;
                }
            }
            car.pos = town.lanes[car.lane].seg.position(car.s, 0.0);
            car.heading = town.heading(car.lane, car.s);
        }
    }

    fn idm_accel(
        &self,
        town: &Town,
        p: &IdmParams,
        i: usize,
        ego: EgoView,
        peds: &Pedestrians,
        time_s: f64,
    ) -> f64 {
        let car = &self.cars[i];
        let path = [car.lane, car.plan[0], car.plan[1]];
        let mut v0 = car.v0;
        let mut gap = f64::INFINITY;
        let mut lead_speed = 0.0;
        // Slow down for turns ahead: v² ≤ v_turn² + 2 b d.
        let mut offset = -car.s;
        for (k, &lane) in path.iter().enumerate() {
            let kappa = town.lanes[lane].seg.curvature().abs();
            if kappa > 0.0 {
                let v_turn = (p.lateral_accel / kappa).sqrt();
                let d = offset.max(0.0);
                let v_allowed = (v_turn * v_turn + 2.0 * 0.6 * p.decel * d).sqrt();
                v0 = v0.min(v_allowed);
            }
            // Stop 1 m before a crossing a walker blocks (unless the front
            // is already past its near edge).
            if peds.any_blocked() {
                for s_c in peds.blocked_on(town, lane) {
                    let d = offset + s_c - CROSSING_HALF_WIDTH - 1.0 - 0.5 * CAR_LENGTH;
                    if d > -1.0 && d < gap {
                        gap = d.max(0.01);
                        lead_speed = 0.0;
                    }
                }
            }
            // Stop at the entry line of a junction this car does not hold.
            if k > 0 {
                if let LaneKind::Connector { node, .. } = town.lanes[lane].kind {
                    let entry = offset - 0.5 * CAR_LENGTH;
                    let red = entry > 0.0 && town.stops_for_light(lane, time_s, entry, car.speed);
                    if town.nodes[node].is_junction() && (car.holds != Some(lane) || red) {
                        let d = offset - 1.0 - 0.5 * CAR_LENGTH;
                        if d < gap {
                            gap = d.max(0.01);
                            lead_speed = 0.0;
                        }
                        break;
                    }
                }
            }
            offset += town.lanes[lane].length();
            if offset > 45.0 {
                break;
            }
        }
        // Leaders in the corridor along the path.
        let fwd = self.forward[i].1;
        // Far away or behind: cannot be a leader within the look-ahead. (Tested
        // before the call: most cars fail it, and the call costs more.)
        let may_lead = |pos: Vec2| {
            let d = pos - car.pos;
            d.norm2() <= LEADER_RANGE * LEADER_RANGE && d.dot(fwd) >= -3.0
        };
        let mut consider = |pos: Vec2, heading: f64, speed: f64, is_ego: bool| {
            let mut offset = -car.s;
            for &lane in &path {
                let seg = &town.lanes[lane].seg;
                let len = seg.length();
                let near = town
                    .local_near(lane, pos)
                    .filter(|&(s, _)| s >= -LEADER_EXTEND && s <= len + LEADER_EXTEND);
                if let Some((s, r)) = near {
                    let lateral = if is_ego {
                        LEADER_LATERAL.1
                    } else {
                        LEADER_LATERAL.0
                    };
                    let aligned = is_ego
                        || wrap_angle(heading - town.heading(lane, s.clamp(0.0, len))).abs() < 1.2;
                    let along = offset + s;
                    if r.abs() < lateral && aligned && along > 0.0 {
                        let g = along - CAR_LENGTH;
                        if g < gap {
                            gap = g.max(0.01);
                            lead_speed = speed;
                        }
                        return;
                    }
                }
                offset += len;
                if offset > 45.0 {
                    return;
                }
            }
        };
        // `may_lead` over the coordinate slices, branch-free (the same
        // arithmetic, so the same cars pass), then the few candidates.
        let (x0, y0) = (car.pos.x, car.pos.y);
        let mut candidates = 0u64;
        for (k, (&x, &y)) in self.xs.iter().zip(&self.ys).enumerate() {
            let (dx, dy) = (x - x0, y - y0);
            let near = dx * dx + dy * dy <= LEADER_RANGE * LEADER_RANGE;
            let ahead = dx * fwd.x + dy * fwd.y >= -3.0;
            candidates |= u64::from(near & ahead) << k;
        }
        candidates &= !(1u64 << i);
        while candidates != 0 {
            let k = candidates.trailing_zeros() as usize;
            candidates &= candidates - 1;
            let other = &self.cars[k];
            consider(other.pos, other.heading, other.speed, false);
        }
        if may_lead(ego.pos) {
            consider(ego.pos, ego.heading, ego.speed, true);
        }
        let v = car.speed;
        let ratio = v / v0.max(0.1);
        // δ = 4 (the default) without a call to pow.
        let power = if p.delta == 4.0 {
            let r2 = ratio * ratio;
            r2 * r2
        } else {
            ratio.powf(p.delta)
        };
        let free = 1.0 - power;
        let interaction = if gap.is_finite() {
            let d_star = p.min_gap
                + (v * p.headway + v * (v - lead_speed) / (2.0 * (p.accel * p.decel).sqrt()))
                    .max(0.0);
            (d_star / gap).powi(2)
        } else {
            0.0
        };
        (p.accel * (free - interaction)).clamp(-9.0, p.accel)
    }
}

/// If the car's next lane is a junction connector: `(connector, distance
/// from the front bumper to the entry)`.
pub fn approaching_junction(town: &Town, car: &Npc) -> Option<(LaneId, f64)> {
    if !matches!(town.lanes[car.lane].kind, LaneKind::Road { .. }) {
        return None;
    }
    match town.lanes[car.plan[0]].kind {
        LaneKind::Connector { node, .. } if town.nodes[node].is_junction() => Some((
            car.plan[0],
            town.lanes[car.lane].length() - car.s - 0.5 * CAR_LENGTH,
        )),
        _ => None,
    }
}

fn pick(town: &Town, lane: LaneId, rng: &mut UailRng) -> LaneId {
    let succ = &town.lanes[lane].succ;
    succ[rng.random_range(0..succ.len())]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::vehicle::rectangles_overlap;
    use crate::rng::rng_from_seed;

    #[test]
    fn npcs_never_collide_with_each_other() {
        for (town, count) in [("town1", 40), ("town2", 35), ("town3", 30)] {
            let town = Town::bundled(town).unwrap();
            let p = IdmParams::default();
            let mut rng = rng_from_seed(3);
            // The ego parked far outside the town.
            let ego = EgoView {
                pos: Vec2::new(-1e4, -1e4),
                heading: 0.0,
                speed: 0.0,
            };
            let mut t = Traffic::spawn(&town, count, &p, ego.pos, &mut rng);
            let none = Pedestrians::none();
            assert_eq!(t.cars.len(), count);
            let start: Vec<Vec2> = t.cars.iter().map(|c| c.pos).collect();
            for step in 0..6000 {
                t.step(&town, &p, ego, &none, 0.1, step as f64 * 0.1, &mut rng);
                for a in 0..t.cars.len() {
                    for b in a + 1..t.cars.len() {
                        let (ca, cb) = (t.cars[a], t.cars[b]);
                        assert!(
                            !rectangles_overlap(
                                (ca.pos, ca.heading),
                                (cb.pos, cb.heading),
                                2.25,
                                1.0
                            ),
                            "{} step {step}: cars {a} and {b} collide",
                            town.name
                        );
                    }
                }
            }
            // Traffic flows: every car moved.
            let moved = t
                .cars
                .iter()
                .zip(&start)
                .filter(|(c, s)| (c.pos - **s).norm() > 20.0)
                .count();
            assert!(moved >= count * 3 / 4, "only {moved} of {count} cars moved");
        }
    }

    #[test]
    fn npcs_stop_for_walkers_and_never_touch_one() {
        use crate::drive::pedestrian::{PedestrianParams, WalkState};
        for (town, count) in [("town1", 40), ("town2", 30), ("town3", 20)] {
            let town = Town::bundled(town).unwrap();
            let p = IdmParams::default();
            let wp = PedestrianParams::default();
            let mut rng = rng_from_seed(5);
            let mut prng = rng_from_seed(6);
            let ego = EgoView {
                pos: Vec2::new(-1e4, -1e4),
                heading: 0.0,
                speed: 0.0,
            };
            let mut t = Traffic::spawn(&town, count, &p, ego.pos, &mut rng);
            let mut peds = Pedestrians::spawn(&town, 40, &wp, &mut prng);
            let mut crossings = 0;
            for step in 0..3000 {
                let now = step as f64 * 0.1;
                t.step(&town, &p, ego, &peds, 0.1, now, &mut rng);
                let before = peds
                    .walkers
                    .iter()
                    .filter(|w| w.state == WalkState::Walking)
                    .count();
                peds.step(
                    &town,
                    &wp,
                    (ego.pos, 0.0, 0.0),
                    &t.cars,
                    now + 0.1,
                    0.1,
                    &mut prng,
                );
                let after = peds
                    .walkers
                    .iter()
                    .filter(|w| w.state == WalkState::Walking)
                    .count();
                crossings += after.saturating_sub(before);
                for (k, c) in t.cars.iter().enumerate() {
                    let hit = peds.touching(c.pos, c.heading, CAR_LENGTH, CAR_WIDTH);
                    assert!(
                        hit.iter()
                            .all(|&i| peds.walkers[i].state != WalkState::Walking),
                        "{} step {step}: car {k} touches walker {hit:?}",
                        town.name
                    );
                }
            }
            assert!(crossings >= 30, "{}: only {crossings} crossings", town.name);
        }
    }
}
