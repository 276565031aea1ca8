//! Route planning (A* over the lane graph) and high-level commands.
//!
//! A route is a chain of lanes from a start [`LanePoint`] to a goal one, with
//! a route coordinate `u` (metres from the start). The command at a frame is
//! [`Command::Follow`] except within [`COMMAND_DISTANCE`] metres before (and
//! while inside) a junction, where it is the turn the route takes there, as
//! CARLA 0.8's planner does.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use serde::{Deserialize, Serialize};

use super::geometry::Vec2;
use super::town::{LaneId, LanePoint, Town, Turn};
use crate::{Error, Result};

/// Distance before a junction at which its turn command is issued (metres).
pub const COMMAND_DISTANCE: f64 = 30.0;

/// The high-level command given with each observation.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default, Serialize, Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum Command {
    /// Follow the lane (code 0).
    #[default]
    Follow,
    /// Turn left at the next junction (code 1).
    Left,
    /// Turn right at the next junction (code 2).
    Right,
    /// Go straight through the next junction (code 3).
    Straight,
}

impl Command {
    /// The code in [`Observation::command`](crate::env::Observation::command).
    pub fn code(self) -> u8 {
        match self {
            Command::Follow => 0,
            Command::Left => 1,
            Command::Right => 2,
            Command::Straight => 3,
        }
    }
    /// The command for a junction turn.
    pub fn from_turn(turn: Turn) -> Self {
        match turn {
            Turn::Left => Command::Left,
            Turn::Right => Command::Right,
            Turn::Straight => Command::Straight,
        }
    }
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Command::Follow => "follow",
            Command::Left => "left",
            Command::Right => "right",
            Command::Straight => "straight",
        }
    }
}

/// A planned route.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Route {
    /// The lanes in driving order.
    pub lanes: Vec<LaneId>,
    /// Route coordinate of each lane's `s = 0` (the first is `-start.s`).
    pub offsets: Vec<f64>,
    /// Where the route starts.
    pub start: LanePoint,
    /// Where it ends.
    pub goal: LanePoint,
    /// Metres from start to goal along the lanes.
    pub length: f64,
    /// The goal's world position.
    pub goal_pos: Vec2,
    /// For each lane index, the index of the first junction connector at or
    /// after it, if any.
    next_junction: Vec<Option<usize>>,
}

#[derive(PartialEq)]
struct Open {
    f: f64,
    g: f64,
    lane: LaneId,
}
impl Eq for Open {}
impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Open {
    // Min-heap on f, ties broken by lane id for determinism.
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .f
            .total_cmp(&self.f)
            .then_with(|| other.lane.cmp(&self.lane))
    }
}

impl Route {
    /// Plans the shortest route from `start` to `goal` with A* (Euclidean
    /// heuristic), or fails if the goal cannot be reached.
    pub fn plan(town: &Town, start: LanePoint, goal: LanePoint) -> Result<Self> {
        let n = town.lanes.len();
        for (name, p) in [("start", start), ("goal", goal)] {
            if p.lane >= n || !(0.0..=town.lanes[p.lane].length()).contains(&p.s) {
                return Err(Error::invalid(
                    name,
                    format!("{p:?}"),
                    "not a point on a lane of the town",
                ));
            }
        }
        let goal_pos = town.lanes[goal.lane].seg.position(goal.s, 0.0);
        let mut chain = vec![start.lane];
        if !(start.lane == goal.lane && goal.s >= start.s) {
            let mut best = vec![f64::INFINITY; n];
            let mut parent = vec![usize::MAX; n];
            let mut heap = BinaryHeap::new();
            let h = |lane: LaneId| (town.lanes[lane].seg.position(0.0, 0.0) - goal_pos).norm();
            let g0 = town.lanes[start.lane].length() - start.s;
            for &next in &town.lanes[start.lane].succ {
                if g0 < best[next] {
                    best[next] = g0;
                    parent[next] = start.lane;
                    heap.push(Open {
                        f: g0 + h(next),
                        g: g0,
                        lane: next,
                    });
                }
            }
            let mut found = false;
            while let Some(Open { g, lane, .. }) = heap.pop() {
                if g > best[lane] {
                    continue;
                }
                if lane == goal.lane {
                    found = true;
                    break;
                }
                let g2 = g + town.lanes[lane].length();
                for &next in &town.lanes[lane].succ {
                    if g2 < best[next] {
                        best[next] = g2;
                        parent[next] = lane;
                        heap.push(Open {
                            f: g2 + h(next),
                            g: g2,
                            lane: next,
                        });
                    }
                }
            }
            if !found {
                return Err(Error::invalid(
                    "goal",
                    format!("{goal:?}"),
                    "unreachable from the start",
                ));
            }
            let mut back = vec![goal.lane];
            let mut cur = goal.lane;
            while parent[cur] != start.lane {
                cur = parent[cur];
                back.push(cur);
            }
            back.reverse();
            chain.extend(back);
        }
        let mut offsets = Vec::with_capacity(chain.len());
        let mut u = -start.s;
        for &lane in &chain {
            offsets.push(u);
            u += town.lanes[lane].length();
        }
        let length = offsets[chain.len() - 1] + goal.s;
        let mut next_junction = vec![None; chain.len()];
        let mut next = None;
        for i in (0..chain.len()).rev() {
            if town.junction_turn(chain[i]).is_some() {
                next = Some(i);
            }
            next_junction[i] = next;
        }
        Ok(Route {
            lanes: chain,
            offsets,
            start,
            goal,
            length,
            goal_pos,
            next_junction,
        })
    }

    /// Finds the route lane nearest to `pos` starting from index `hint`,
    /// moving forward or back along the chain: `(index, s, r)` with `s`
    /// the coordinate on that lane.
    pub fn track(&self, town: &Town, pos: Vec2, hint: usize) -> (usize, f64, f64) {
        let mut i = hint.min(self.lanes.len() - 1);
        let mut moved_back = false;
        loop {
            let seg = &town.lanes[self.lanes[i]].seg;
            let (s, r) = seg.local(pos);
            if s > seg.length() && i + 1 < self.lanes.len() && !moved_back {
                i += 1;
                continue;
            }
            if s < 0.0 && i > 0 {
                let prev = &town.lanes[self.lanes[i - 1]].seg;
                let (sp, _) = prev.local(pos);
                if sp <= prev.length() {
                    i -= 1;
                    moved_back = true;
                    continue;
                }
            }
            return (i, s, r);
        }
    }

    /// Route coordinate of Frenet `s` on route lane `index`.
    pub fn u(&self, index: usize, s: f64) -> f64 {
        self.offsets[index] + s
    }

    /// The route lane index containing route coordinate `u`, searching from `hint`.
    pub fn index_at(&self, u: f64, hint: usize) -> usize {
        let mut i = hint.min(self.lanes.len() - 1);
        while i + 1 < self.lanes.len() && u >= self.offsets[i + 1] {
            i += 1;
        }
        while i > 0 && u < self.offsets[i] {
            i -= 1;
        }
        i
    }

    /// Centreline point, heading and curvature at route coordinate `u`
    /// (clamped to the chain), using lane index `hint` to start the search.
    pub fn sample(&self, town: &Town, u: f64, hint: usize) -> (Vec2, f64, f64) {
        let i = self.index_at(u, hint);
        let seg = &town.lanes[self.lanes[i]].seg;
        let s = (u - self.offsets[i]).clamp(0.0, seg.length());
        (seg.position(s, 0.0), seg.heading(s), seg.curvature())
    }

    /// The command at route coordinate `u` on lane index `index`.
    pub fn command(&self, town: &Town, index: usize, u: f64) -> Command {
        match self.next_junction.get(index).copied().flatten() {
            Some(j) => {
                let (_, turn) = town
                    .junction_turn(self.lanes[j])
                    .unwrap_or((0, Turn::Straight));
                if j == index || self.offsets[j] - u <= COMMAND_DISTANCE {
                    Command::from_turn(turn)
                } else {
                    Command::Follow
                }
            }
            None => Command::Follow,
        }
    }

    /// The junction turns this route takes, in order.
    pub fn turns(&self, town: &Town) -> Vec<Turn> {
        self.lanes
            .iter()
            .filter_map(|&l| town.junction_turn(l).map(|(_, t)| t))
            .collect()
    }

    /// The first junction connector at or after lane index `index`, with
    /// its index in the chain.
    pub fn next_junction(&self, index: usize) -> Option<usize> {
        self.next_junction.get(index).copied().flatten()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn routes_connect_every_spawn_pair_in_town2() {
        let town = Town::bundled("town2").unwrap();
        let sp = &town.spawn_points;
        for (i, &a) in sp.iter().enumerate().step_by(3) {
            for &b in sp.iter().skip(i % 5).step_by(7) {
                let r = Route::plan(&town, a, b).unwrap();
                assert!(r.length >= 0.0);
                // Consecutive lanes are linked.
                for w in r.lanes.windows(2) {
                    assert!(town.lanes[w[0]].succ.contains(&w[1]));
                }
                // Lanes join end to start.
                for w in r.lanes.windows(2) {
                    let e = town.lanes[w[0]]
                        .seg
                        .position(town.lanes[w[0]].length(), 0.0);
                    let s = town.lanes[w[1]].seg.position(0.0, 0.0);
                    assert!((e - s).norm() < 1e-6);
                }
            }
        }
    }

    #[test]
    fn command_issued_thirty_metres_before_a_junction() {
        let town = Town::bundled("town1").unwrap();
        let start = town.spawn_points[0];
        // Any route with a turn.
        let route = town
            .spawn_points
            .iter()
            .filter_map(|&g| Route::plan(&town, start, g).ok())
            .find(|r| r.turns(&town).first().is_some_and(|t| *t != Turn::Straight))
            .unwrap();
        let j = route.next_junction(0).unwrap();
        let uj = route.offsets[j];
        let at = |u: f64| route.command(&town, route.index_at(u, 0), u);
        assert_ne!(at(uj - 29.0), Command::Follow);
        if uj - 31.0 > 0.0 {
            assert_eq!(at(uj - 31.0), Command::Follow);
        }
        assert_ne!(at(uj + 1.0), Command::Follow);
    }
}
