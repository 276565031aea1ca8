//! A coarse spatial index of lanes for nearest-lane queries.

use super::lane::{Lane, LaneId};
use super::raster::Raster;
use crate::drive::geometry::Vec2;

#[derive(Debug, Clone)]
pub(super) struct LaneGrid {
    pub(super) origin: Vec2,
    pub(super) cell: f64,
    pub(super) width: usize,
    pub(super) height: usize,
    pub(super) lanes: Vec<Vec<LaneId>>,
}

impl LaneGrid {
    pub(super) fn build(lanes: &[Lane], raster: &Raster) -> Self {
        let cell = 8.0;
        let origin = raster.origin;
        let width = (raster.width as f64 * raster.resolution / cell).ceil() as usize + 1;
        let height = (raster.height as f64 * raster.resolution / cell).ceil() as usize + 1;
        let mut cells: Vec<Vec<LaneId>> = vec![Vec::new(); width * height];
        for (id, lane) in lanes.iter().enumerate() {
            let n = (lane.length() / 1.0).ceil() as usize + 1;
            for i in 0..=n {
                let s = lane.length() * i as f64 / n as f64;
                let p = lane.seg.position(s, 0.0);
                let cx = ((p.x - origin.x) / cell).floor() as i64;
                let cy = ((p.y - origin.y) / cell).floor() as i64;
                // Neighbours too, so any point within one cell of a lane sees it.
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (x, y) = (cx + dx, cy + dy);
                        if x >= 0 && y >= 0 && (x as usize) < width && (y as usize) < height {
                            let list = &mut cells[y as usize * width + x as usize];
                            if !list.contains(&id) {
                                list.push(id);
                            }
                        }
                    }
                }
            }
        }
        LaneGrid {
            origin,
            cell,
            width,
            height,
            lanes: cells,
        }
    }

    pub(super) fn cell_of(&self, p: Vec2) -> Option<usize> {
        let fx = (p.x - self.origin.x) / self.cell;
        let fy = (p.y - self.origin.y) / self.cell;
        // As in `Raster::at`: the cast truncates, which is the floor once
        // negative values are out.
        if fx < 0.0 || fy < 0.0 {
            return None;
        }
        let (cx, cy) = (fx as usize, fy as usize);
        if cx >= self.width || cy >= self.height {
            return None;
        }
        Some(cy * self.width + cx)
    }
}
