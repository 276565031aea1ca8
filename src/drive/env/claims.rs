//! Route tracking, replanning and the ego's junction reservations.

use super::{DriveEnv, EGO_BIT};
use crate::drive::geometry::wrap_angle;
use crate::drive::route::Route;
use crate::drive::town::{LaneKind, LanePoint};
use crate::drive::traffic::claim_distance;

impl DriveEnv {
    pub(super) fn track_and_claim(&mut self) {
        let town = &*self.town;
        let (mut idx, mut s, mut r) = self.route.track(town, self.ego.pos, self.scene.route_index);
        if r.abs() > self.cfg.replan_distance_m {
            if let Some((lane, sl, rl)) = town.nearest_lane(self.ego.pos, self.ego.heading) {
                if rl.abs() < r.abs() && lane != self.route.lanes[idx] {
                    let start = LanePoint {
                        lane,
                        s: sl.clamp(0.0, town.lanes[lane].length()),
                    };
                    if let Ok(route) = Route::plan(town, start, self.route.goal) {
                        self.route = route;
                        (idx, s, r) = self.route.track(town, self.ego.pos, 0);
                    }
                }
            }
        }
        let u = self.route.u(idx, s);
        let lane = &town.lanes[self.route.lanes[idx]];
        self.scene.route_index = idx;
        self.scene.u = u;
        self.scene.lateral = r;
        self.scene.heading_error = wrap_angle(
            self.ego.heading - town.heading(self.route.lanes[idx], s.clamp(0.0, lane.length())),
        );
        let j = town.junction_half_size;
        let half_len = 0.5 * self.cfg.vehicle.length;
        if let Some(node) = self.ego_holds {
            if town.nodes[node].area_distance(self.ego.pos) > j + half_len + 0.5 {
                let approaching = self.route.next_junction(idx).is_some_and(|k| {
                    town.junction_turn(self.route.lanes[k]).map(|t| t.0) == Some(node)
                        && self.route.offsets[k] - u < claim_distance(self.ego.speed) + half_len
                });
                if !approaching {
                    self.traffic.release_node(town, node, EGO_BIT);
                    self.ego_holds = None;
                }
            }
        }
        // Held, not entered, and now the light says stop (and the car surely
        // can, braking at 4 m/s²): give it back.
        if let (Some(node), Some(k)) = (self.ego_holds, self.route.next_junction(idx)) {
            let conn = self.route.lanes[k];
            if k != idx && town.junction_turn(conn).map(|t| t.0) == Some(node) {
                let dist = self.route.offsets[k] - u - half_len;
                let can_stop = dist > self.ego.speed * self.ego.speed / 8.0 + 1.0;
                if can_stop && town.stops_for_light(conn, self.time_s(), dist, self.ego.speed) {
                    self.traffic.release_node(town, node, EGO_BIT);
                    self.ego_holds = None;
                }
            }
        }
        let mut waits_for = None;
        if self.ego_holds.is_none() {
            if let Some(k) = self.route.next_junction(idx) {
                let conn = self.route.lanes[k];
                if let LaneKind::Connector { node, .. } = town.lanes[conn].kind {
                    let dist = self.route.offsets[k] - u - half_len;
                    let stop = town.stops_for_light(conn, self.time_s(), dist, self.ego.speed);
                    if k == idx
                        || (dist <= claim_distance(self.ego.speed)
                            && !stop
                            && self.traffic.can_claim(town, conn, EGO_BIT))
                    {
                        self.traffic.claim(town, conn, EGO_BIT);
                        self.ego_holds = Some(node);
                    } else if dist <= claim_distance(self.ego.speed) && !stop {
                        // Waiting at a red light is no claim to go first.
                        waits_for = Some(conn);
                    }
                }
            }
        }
        self.traffic.set_waiting(town, EGO_BIT, waits_for);
        // A car inside a junction area off its reserved path (or with none)
        // reserves the whole junction, wherever it came from.
        for (n, node) in town.nodes.iter().enumerate() {
            if node.is_junction() && node.area_distance(self.ego.pos) < j {
                if self.ego_holds != Some(n) || r.abs() > 1.5 {
                    if let Some(old) = self.ego_holds.filter(|&o| o != n) {
                        self.traffic.release_node(town, old, EGO_BIT);
                    }
                    self.traffic.claim_all(town, n, EGO_BIT);
                    self.ego_holds = Some(n);
                }
                break;
            }
        }
    }
}
