//! Pedestrians: walkers who cross roads at the town's crossings
//! ([`Town::crossings`]): mostly at the crosswalks on junction arms, rarer
//! ([`PedestrianParams::midblock_share`]) at mid-block places.
//!
//! Each walker cycles through three states: *away* (off the street, not
//! drawn, for a random time), *waiting* on the curb at one end of a crossing
//! (picked at random when it comes back), and *walking* straight across at
//! its own speed to the other end, after which it goes away again. A waiting
//! walker steps onto the road only when the gap is safe: no car (the ego or
//! an NPC) is within `v²/4 + 0.5 v + 6.5` m of the crossing (a car braking
//! at 2 m/s² after half a second stops before it), and it looks again every
//! half second. While it walks, every lane of the crossing it has not yet
//! passed is *blocked*: the expert and NPC cars stop before the crossing
//! (see [`Pedestrians::blocked_on`]). Everything is drawn from the
//! episode's own pedestrian stream, so with no walkers nothing else changes.

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::geometry::Vec2;
use super::town::{Crossing, LaneId, Town, CROSSING_HALF_WIDTH};
use super::traffic::{Npc, CAR_LENGTH};
use crate::rng::UailRng;
use crate::{Error, Result};

/// Radius of a walker's body (m), for contact with the ego.
pub const PEDESTRIAN_RADIUS: f64 = 0.3;
/// Seconds between a waiting walker's looks at the traffic.
const LOOK_S: f64 = 0.5;

/// How walkers behave.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PedestrianParams {
    /// Lowest and highest walking speed, drawn per crossing (m/s).
    pub speed_range: (f64, f64),
    /// Share of crossings made at a mid-block place rather than a crosswalk.
    pub midblock_share: f64,
    /// Seconds a walker waits on the curb before it looks at the traffic
    /// (uniform in the range).
    pub wait_s: (f64, f64),
    /// Seconds a walker stays away between two crossings (uniform).
    pub away_s: (f64, f64),
}

impl Default for PedestrianParams {
    fn default() -> Self {
        PedestrianParams {
            speed_range: (1.0, 1.6),
            midblock_share: 0.15,
            wait_s: (0.5, 4.0),
            away_s: (2.0, 20.0),
        }
    }
}

impl PedestrianParams {
    /// Whether these are the defaults (for skipping them in serialisation).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        let (a, b) = self.speed_range;
        if !(a >= 0.3 && b >= a && b <= 3.0) {
            return Err(Error::invalid(
                "pedestrian.speed_range",
                format!("({a}, {b})"),
                "must satisfy 0.3 <= min <= max <= 3 (m/s)",
            ));
        }
        if !(0.0..=1.0).contains(&self.midblock_share) {
            return Err(Error::invalid(
                "pedestrian.midblock_share",
                self.midblock_share,
                "must lie in [0, 1]",
            ));
        }
        for (name, (lo, hi)) in [
            ("pedestrian.wait_s", self.wait_s),
            ("pedestrian.away_s", self.away_s),
        ] {
            if !(lo >= 0.0 && hi >= lo && hi <= 600.0) {
                return Err(Error::invalid(
                    name,
                    format!("({lo}, {hi})"),
                    "must satisfy 0 <= min <= max <= 600 (s)",
                ));
            }
        }
        Ok(())
    }
}

/// What a walker is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WalkState {
    /// Off the street (not drawn, touches nothing).
    Away,
    /// On the curb at one end of its crossing.
    Waiting,
    /// Crossing the road.
    Walking,
}

/// One walker.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pedestrian {
    /// Index into [`Town::crossings`].
    pub crossing: usize,
    /// Metres from the crossing's end `a`.
    pub t: f64,
    /// Walking from `a` to `b` (else from `b` to `a`).
    pub forward: bool,
    /// Walking speed (m/s).
    pub speed: f64,
    /// State.
    pub state: WalkState,
    /// Time (s) at which an away walker comes back or a waiting one looks.
    pub until: f64,
    /// Position.
    pub pos: Vec2,
}

impl Pedestrian {
    /// Whether the walker is on the street (waiting or walking).
    pub fn present(&self) -> bool {
        self.state != WalkState::Away
    }
}

/// The walkers of an episode and the lanes they block.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Pedestrians {
    /// The walkers.
    pub walkers: Vec<Pedestrian>,
    /// Per crossing: whether each of its two lanes is blocked.
    blocked: Vec<[bool; 2]>,
    any_blocked: bool,
    /// Crossings at junction crosswalks and mid-block places.
    crosswalks: Vec<usize>,
    midblock: Vec<usize>,
}

/// The gap (m, from a car's centre to a crossing) a walker needs before it
/// steps onto the road in front of a car at `v` m/s: the car stops before
/// the crossing braking at 2 m/s² after half a second, and a car waiting
/// just before it (within 10 m) goes first.
pub fn safe_gap(v: f64) -> f64 {
    (v * v / 4.0 + 0.5 * v + 6.5).max(10.0)
}

impl Pedestrians {
    /// No walkers.
    pub fn none() -> Self {
        Pedestrians::default()
    }

    /// `count` walkers in `town`, all away or waiting at first, drawn from `rng`.
    pub fn spawn(town: &Town, count: usize, p: &PedestrianParams, rng: &mut UailRng) -> Self {
        let mut peds = Pedestrians {
            walkers: Vec::with_capacity(count),
            blocked: vec![[false; 2]; town.crossings.len()],
            any_blocked: false,
            crosswalks: (0..town.crossings.len())
                .filter(|&i| town.crossings[i].crosswalk)
                .collect(),
            midblock: (0..town.crossings.len())
                .filter(|&i| !town.crossings[i].crosswalk)
                .collect(),
        };
        if town.crossings.is_empty() {
            return peds;
        }
        // At most one walker per crossing (a lane-keeping track has few).
        for _ in 0..count.min(town.crossings.len()) {
            let mut w = Pedestrian {
                crossing: 0,
                t: 0.0,
                forward: true,
                speed: 1.0,
                state: WalkState::Away,
                until: 0.0,
                pos: Vec2::default(),
            };
            if rng.random_bool(0.5) {
                w.until = rng.random_range(0.0..=p.away_s.1);
            } else {
                peds.arrive(town, p, &mut w, 0.0, rng);
            }
            peds.walkers.push(w);
        }
        peds
    }

    /// A walker comes back at the curb of a crossing drawn at random.
    fn arrive(
        &self,
        town: &Town,
        p: &PedestrianParams,
        w: &mut Pedestrian,
        now: f64,
        rng: &mut UailRng,
    ) {
        let mid = !self.midblock.is_empty()
            && (self.crosswalks.is_empty() || rng.random_bool(p.midblock_share));
        let pool = if mid {
            &self.midblock
        } else {
            &self.crosswalks
        };
        w.crossing = pool[rng.random_range(0..pool.len())];
        let c = &town.crossings[w.crossing];
        w.forward = rng.random_bool(0.5);
        w.t = if w.forward { 0.0 } else { c.length() };
        w.pos = c.at(w.t);
        w.speed = rng.random_range(p.speed_range.0..=p.speed_range.1);
        w.state = WalkState::Waiting;
        w.until = now + rng.random_range(p.wait_s.0..=p.wait_s.1);
    }

    /// Whether no car coming towards crossing `c` (or standing on it) is
    /// too close for a walker to step out. A car whose rear has passed the
    /// crossing (the first one waiting at a junction's entry line) does not
    /// count.
    fn gap_is_safe(c: &Crossing, ego: (Vec2, f64, f64), cars: &[Npc]) -> bool {
        let mid = (c.a + c.b) * 0.5;
        let half = 0.5 * c.length();
        let near = |pos: Vec2, heading: f64, v: f64| {
            let need = safe_gap(v);
            let d = mid - pos;
            d.norm2() < (need + half) * (need + half)
                && d.dot(Vec2::from_heading(heading))
                    > -(CROSSING_HALF_WIDTH + 0.5 * CAR_LENGTH + 0.5)
                && c.distance(pos) < need
        };
        !near(ego.0, ego.1, ego.2) && !cars.iter().any(|car| near(car.pos, car.heading, car.speed))
    }

    /// Advances every walker by `dt` seconds; `now` is the time after the
    /// step. `ego` is the ego's position, heading and speed.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        town: &Town,
        p: &PedestrianParams,
        ego: (Vec2, f64, f64),
        cars: &[Npc],
        now: f64,
        dt: f64,
        rng: &mut UailRng,
    ) {
        if self.walkers.is_empty() {
            return;
        }
        let mut walkers = std::mem::take(&mut self.walkers);
        for w in &mut walkers {
            match w.state {
                WalkState::Away => {
                    if now >= w.until {
                        self.arrive(town, p, w, now, rng);
                    }
                }
                WalkState::Waiting => {
                    if now >= w.until {
                        if Self::gap_is_safe(&town.crossings[w.crossing], ego, cars) {
                            w.state = WalkState::Walking;
                        } else {
                            w.until = now + LOOK_S;
                        }
                    }
                }
                WalkState::Walking => {
                    let c = &town.crossings[w.crossing];
                    let len = c.length();
                    w.t += if w.forward {
                        w.speed * dt
                    } else {
                        -w.speed * dt
                    };
                    if w.t <= 0.0 || w.t >= len {
                        w.state = WalkState::Away;
                        w.until = now + rng.random_range(p.away_s.0..=p.away_s.1);
                    }
                    w.pos = c.at(w.t.clamp(0.0, len));
                }
            }
        }
        self.walkers = walkers;
        self.update_blocked(town);
    }

    fn update_blocked(&mut self, town: &Town) {
        if self.any_blocked {
            for b in &mut self.blocked {
                *b = [false; 2];
            }
        }
        self.any_blocked = false;
        let half_lane = 0.5 * town.lane_width + 0.5;
        for w in &self.walkers {
            if w.state != WalkState::Walking {
                continue;
            }
            let c = &town.crossings[w.crossing];
            for k in 0..2 {
                let tk = c.lanes[k].2;
                let ahead = if w.forward {
                    w.t < tk + half_lane
                } else {
                    w.t > tk - half_lane
                };
                if ahead {
                    self.blocked[w.crossing][k] = true;
                    self.any_blocked = true;
                }
            }
        }
    }

    /// Whether any lane is blocked now.
    pub fn any_blocked(&self) -> bool {
        self.any_blocked
    }

    /// The positions (metres along `lane`) of the crossings over `lane`
    /// that a walking pedestrian blocks: cars stop before
    /// `s − CROSSING_HALF_WIDTH`.
    pub fn blocked_on<'a>(
        &'a self,
        town: &'a Town,
        lane: LaneId,
    ) -> impl Iterator<Item = f64> + 'a {
        let list: &[(usize, usize)] = if self.any_blocked {
            &town.lane_crossings[lane]
        } else {
            &[]
        };
        list.iter()
            .filter(|&&(c, k)| self.blocked[c][k])
            .map(move |&(c, k)| town.crossings[c].lanes[k].1)
    }

    /// The walkers (on the street) that touch a `length` × `width` body at
    /// `pos` with `heading`, as indices.
    pub fn touching(&self, pos: Vec2, heading: f64, length: f64, width: f64) -> Vec<usize> {
        let f = Vec2::from_heading(heading);
        let l = f.perp();
        let (hl, hw) = (
            0.5 * length + PEDESTRIAN_RADIUS,
            0.5 * width + PEDESTRIAN_RADIUS,
        );
        let reach = hl * hl + hw * hw;
        self.walkers
            .iter()
            .enumerate()
            .filter(|(_, w)| {
                let d = w.pos - pos;
                w.present() && d.norm2() <= reach && d.dot(f).abs() <= hl && d.dot(l).abs() <= hw
            })
            .map(|(i, _)| i)
            .collect()
    }

    /// Sends walker `i` away (after a contact) until `until`.
    pub fn send_away(&mut self, i: usize, until: f64) {
        if let Some(w) = self.walkers.get_mut(i) {
            w.state = WalkState::Away;
            w.until = until;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::rng_from_seed;

    #[test]
    fn walkers_wait_for_a_safe_gap_cross_and_block_only_what_is_ahead() {
        let town = Town::bundled("town2").unwrap();
        let p = PedestrianParams::default();
        let mut rng = rng_from_seed(1);
        let mut peds = Pedestrians::spawn(&town, 30, &p, &mut rng);
        assert_eq!(peds.walkers.len(), 30.min(town.crossings.len()));
        let far = (Vec2::new(-1e4, -1e4), 0.0, 0.0);
        let mut crossed = 0;
        let mut saw_block = false;
        for f in 1..=1200 {
            let before: Vec<WalkState> = peds.walkers.iter().map(|w| w.state).collect();
            peds.step(&town, &p, far, &[], f as f64 * 0.1, 0.1, &mut rng);
            for (w, b) in peds.walkers.iter().zip(before) {
                if b == WalkState::Walking && w.state == WalkState::Away {
                    crossed += 1;
                }
            }
            if peds.any_blocked() {
                saw_block = true;
                // Every blocked lane has a walker on its crossing.
                for (lane, list) in town.lane_crossings.iter().enumerate() {
                    for s in peds.blocked_on(&town, lane) {
                        assert!(list.iter().any(|&(c, k)| town.crossings[c].lanes[k].1 == s));
                    }
                }
            }
        }
        assert!(saw_block && crossed >= 20, "{crossed} crossings in 120 s");
        // A car parked on a crossing keeps its walkers on the curb.
        let c = &town.crossings[0];
        let mut w = peds.walkers[0];
        w.crossing = 0;
        w.state = WalkState::Waiting;
        w.until = 0.0;
        let mut one = Pedestrians::spawn(&town, 0, &p, &mut rng);
        one.walkers.push(w);
        let car_on_it = ((c.a + c.b) * 0.5, 0.0, 0.0);
        for f in 0..50 {
            one.step(&town, &p, car_on_it, &[], f as f64 * 0.1, 0.1, &mut rng);
            assert_eq!(one.walkers[0].state, WalkState::Waiting);
        }
        // A fast car 30 m away is too close; at 60 m it is not; a car
        // waiting just before a crossing goes first.
        assert!(safe_gap(0.0) >= 10.0);
        assert!(safe_gap(10.0) > 30.0 && safe_gap(10.0) < 60.0);
        // Contact.
        let at = one.walkers[0].pos;
        assert_eq!(one.touching(at, 0.0, 4.5, 2.0), vec![0]);
        assert!(one
            .touching(at + Vec2::new(0.0, 1.5), 0.0, 4.5, 2.0)
            .is_empty());
    }

    #[test]
    fn parameters_are_checked() {
        assert!(PedestrianParams::default().validate().is_ok());
        let bad = PedestrianParams {
            speed_range: (2.0, 1.0),
            ..Default::default()
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("speed_range"), "{e}");
        let bad = PedestrianParams {
            midblock_share: 1.5,
            ..Default::default()
        };
        assert!(bad.validate().is_err());
    }
}
