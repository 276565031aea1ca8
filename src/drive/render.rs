//! Map-view pictures: a town's ground plan with trajectories and markers,
//! written as PNG (or SVG) with plotters. Text uses the DejaVu Sans font
//! bundled in `assets/fonts/`, registered with plotters' `ab_glyph` font
//! backend, so no system font library is needed. The paper's Fig. 4 draws
//! uncertain frames as red circles and infractions as blue ones:
//! [`MarkerKind::Uncertain`] and [`MarkerKind::Infraction`]. The plan also
//! shows the crosswalks (white stripes), the traffic lights as bars across
//! each approach's lane at its stop line in their colour at a chosen time
//! ([`MapView::lights_at`], 0 s by default), and walkers added with
//! [`MapView::add_walkers`] (purple dots).
//!
//! ```no_run
//! use uail::drive::render::{MapView, MarkerKind};
//! use uail::drive::{geometry::Vec2, Town};
//! let town = Town::bundled("town2")?;
//! let mut view = MapView::new(&town).title("town2");
//! view.add_trajectory(vec![Vec2::new(0.0, -2.0), Vec2::new(60.0, -2.0)], [0, 120, 0]);
//! view.add_marker(Vec2::new(30.0, -2.0), MarkerKind::Uncertain);
//! view.save_png("town2.png")?;
//! # Ok::<(), uail::Error>(())
//! ```

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::element::BitMapElement;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

use super::geometry::Vec2;
use super::town::{ground, LightState, Town, CROSSING_CURB, CROSSING_HALF_WIDTH};
use crate::{Error, Result};

/// The bundled font (DejaVu Sans, Bitstream Vera license; see
/// `assets/fonts/DejaVuSans-LICENSE.txt`).
pub const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
/// The family name it is registered under.
pub const FONT_FAMILY: &str = "sans-serif";

/// Registers the bundled font with plotters (once per process).
pub fn ensure_font() -> Result<()> {
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok = *DONE.get_or_init(|| register_font(FONT_FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(Error::Internal {
            what: "the bundled font assets/fonts/DejaVuSans.ttf",
            reason: "plotters could not parse it".into(),
        })
    }
}

/// What a marker shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MarkerKind {
    /// A frame where the learner was uncertain (red circle).
    Uncertain,
    /// An infraction (blue circle).
    Infraction,
    /// A route start (green dot).
    Start,
    /// A route goal (orange dot).
    Goal,
}

/// A map view under construction.
#[derive(Debug, Clone)]
pub struct MapView<'a> {
    town: &'a Town,
    pixels_per_meter: f64,
    title: Option<String>,
    trajectories: Vec<(Vec<Vec2>, [u8; 3])>,
    markers: Vec<(Vec2, MarkerKind)>,
    light_time: Option<f64>,
    walkers: Vec<Vec2>,
}

impl<'a> MapView<'a> {
    /// A view of `town` at 2 pixels per metre.
    pub fn new(town: &'a Town) -> Self {
        MapView {
            town,
            pixels_per_meter: 2.0,
            title: None,
            trajectories: Vec::new(),
            markers: Vec::new(),
            light_time: Some(0.0),
            walkers: Vec::new(),
        }
    }

    /// Draws the lights in their state at `t` seconds (`None`: no lights,
    /// as under a preset with lights off).
    pub fn lights_at(mut self, t: Option<f64>) -> Self {
        self.light_time = t;
        self
    }

    /// Adds walkers (purple dots) at these positions.
    pub fn add_walkers(&mut self, positions: impl IntoIterator<Item = Vec2>) {
        self.walkers.extend(positions);
    }

    /// Sets the scale (0.5 to 10 pixels per metre).
    pub fn scale(mut self, pixels_per_meter: f64) -> Result<Self> {
        if !(0.5..=10.0).contains(&pixels_per_meter) {
            return Err(Error::invalid(
                "pixels_per_meter",
                pixels_per_meter,
                "must lie in [0.5, 10]",
            ));
        }
        self.pixels_per_meter = pixels_per_meter;
        Ok(self)
    }

    /// Sets a title drawn in the top-left corner.
    pub fn title(mut self, title: impl Into<String>) -> Self {
        self.title = Some(title.into());
        self
    }

    /// Adds a polyline in world metres with an RGB colour.
    pub fn add_trajectory(&mut self, points: Vec<Vec2>, color: [u8; 3]) {
        self.trajectories.push((points, color));
    }

    /// Adds a marker.
    pub fn add_marker(&mut self, pos: Vec2, kind: MarkerKind) {
        self.markers.push((pos, kind));
    }

    /// Image size in pixels.
    pub fn size(&self) -> (u32, u32) {
        let r = &self.town.raster;
        let k = self.pixels_per_meter;
        (
            (r.width as f64 * r.resolution * k).ceil() as u32,
            (r.height as f64 * r.resolution * k).ceil() as u32,
        )
    }

    fn to_px(&self, p: Vec2) -> (i32, i32) {
        let r = &self.town.raster;
        let (_, h) = self.size();
        let k = self.pixels_per_meter;
        (
            ((p.x - r.origin.x) * k).round() as i32,
            h as i32 - ((p.y - r.origin.y) * k).round() as i32,
        )
    }

    fn ground_rgb(&self) -> Vec<u8> {
        let (w, h) = self.size();
        let r = &self.town.raster;
        let k = self.pixels_per_meter;
        let mut buf = Vec::with_capacity((w * h * 3) as usize);
        for row in 0..h {
            for col in 0..w {
                let p = Vec2::new(
                    r.origin.x + (col as f64 + 0.5) / k,
                    r.origin.y + (h as f64 - row as f64 - 0.5) / k,
                );
                let g = r.at(p);
                let rgb = if g & ground::MARK != 0 {
                    [245, 245, 235]
                } else {
                    match g & ground::KIND {
                        ground::BUILDING => [214, 222, 206],
                        ground::SIDEWALK => [170, 168, 160],
                        _ => [92, 92, 98],
                    }
                };
                buf.extend_from_slice(&rgb);
            }
        }
        buf
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        // `DB::ErrorType` need not be `'static`, so the source is kept as text.
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| Error::Figure {
            what: "the map view".into(),
            source: e.to_string().into(),
        };
        let (w, h) = self.size();
        let bitmap = BitMapElement::with_owned_buffer((0, 0), (w, h), self.ground_rgb())
            .ok_or_else(|| Error::Internal {
                what: "map view rendering",
                reason: "ground buffer has the wrong size".into(),
            })?;
        root.draw(&bitmap).map_err(err)?;
        let quad = |centre: Vec2, along: Vec2, hl: f64, hw: f64| -> Vec<(i32, i32)> {
            let across = along.perp();
            [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
                .iter()
                .map(|&(a, b)| self.to_px(centre + along * (a * hl) + across * (b * hw)))
                .collect()
        };
        let stripe = RGBColor(245, 245, 235).filled();
        for c in self.town.crossings.iter().filter(|c| c.crosswalk) {
            let d = c.b - c.a;
            let u = d * (1.0 / d.norm());
            let mid = (c.a + c.b) * 0.5;
            let half = 0.5 * c.length() - CROSSING_CURB;
            let mut t = -half + 0.5;
            while t < half {
                root.draw(&Polygon::new(
                    quad(mid + u * t, u, 0.5, CROSSING_HALF_WIDTH),
                    stripe,
                ))
                .map_err(err)?;
                t += 2.0;
            }
        }
        if let Some(time) = self.light_time {
            let hw = 0.5 * self.town.lane_width;
            for line in &self.town.stop_lines {
                let color = match self.town.lights[line.light].state(line.road, time).0 {
                    LightState::Red => RGBColor(230, 20, 20),
                    LightState::Amber => RGBColor(250, 170, 0),
                    LightState::Green => RGBColor(20, 190, 60),
                };
                let along = Vec2::from_heading(line.heading);
                root.draw(&Polygon::new(
                    quad(line.pos, along, 0.6, hw),
                    color.filled(),
                ))
                .map_err(err)?;
            }
        }
        for &p in &self.walkers {
            root.draw(&Circle::new(
                self.to_px(p),
                3,
                RGBColor(170, 40, 200).filled(),
            ))
            .map_err(err)?;
        }
        for (points, c) in &self.trajectories {
            let px: Vec<(i32, i32)> = points.iter().map(|&p| self.to_px(p)).collect();
            root.draw(&PathElement::new(
                px,
                RGBColor(c[0], c[1], c[2]).stroke_width(2),
            ))
            .map_err(err)?;
        }
        for &(p, kind) in &self.markers {
            let at = self.to_px(p);
            let style = match kind {
                MarkerKind::Uncertain => RED.stroke_width(2),
                MarkerKind::Infraction => BLUE.stroke_width(2),
                MarkerKind::Start => RGBColor(0, 160, 0).filled(),
                MarkerKind::Goal => RGBColor(255, 140, 0).filled(),
            };
            let radius = match kind {
                MarkerKind::Uncertain | MarkerKind::Infraction => 7,
                _ => 5,
            };
            root.draw(&Circle::new(at, radius, style)).map_err(err)?;
        }
        let font = (FONT_FAMILY, 18).into_font().color(&BLACK);
        if let Some(t) = &self.title {
            root.draw(&Text::new(t.clone(), (10, 10), font.clone()))
                .map_err(err)?;
        }
        let legend = "red: uncertain frame   blue: infraction   green: start   orange: goal   \
                      bars: lights   stripes: crosswalks   purple: walkers";
        root.draw(&Text::new(
            legend,
            (10, h as i32 - 24),
            (FONT_FAMILY, 14).into_font().color(&BLACK),
        ))
        .map_err(err)?;
        root.present().map_err(err)?;
        Ok(())
    }

    /// Writes a PNG.
    pub fn save_png(&self, path: impl AsRef<Path>) -> Result<()> {
        ensure_font()?;
        let path = path.as_ref();
        let root = BitMapBackend::new(path, self.size()).into_drawing_area();
        self.draw(&root).map_err(|e| match e {
            Error::Figure { source, .. } => Error::Figure {
                what: path.display().to_string(),
                source,
            },
            other => other,
        })
    }

    /// Renders into an RGB buffer (`width * height * 3` bytes).
    pub fn render_rgb(&self) -> Result<(u32, u32, Vec<u8>)> {
        ensure_font()?;
        let (w, h) = self.size();
        let mut buf = vec![0u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            self.draw(&root)?;
        }
        Ok((w, h, buf))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_markers_in_their_colours() {
        let town = Town::bundled("town2").unwrap();
        let mut view = MapView::new(&town).title("town2");
        let lane = &town.lanes[0];
        let p = lane.seg.position(0.5 * lane.length(), 0.0);
        view.add_marker(p, MarkerKind::Infraction);
        let (w, _, buf) = view.render_rgb().unwrap();
        let (x, y) = view.to_px(p);
        // The circle's rim, 7 px to the right of the centre, is blue.
        let i = ((y as u32 * w + (x + 7) as u32) * 3) as usize;
        assert!(buf[i + 2] > 200 && buf[i] < 60, "{:?}", &buf[i..i + 3]);
        // Crosswalk stripes are drawn (white on the road), and lights.
        let c = town.crossings.iter().find(|c| c.crosswalk).unwrap();
        let (x, y) = view.to_px((c.a + c.b) * 0.5 + (c.b - c.a) * (0.5 / c.length()));
        let i = ((y as u32 * w + x as u32) * 3) as usize;
        assert!(buf[i] > 230 && buf[i + 2] > 220, "{:?}", &buf[i..i + 3]);
        // The title was drawn in black somewhere in the corner.
        let dark = (0..30u32)
            .flat_map(|r| (0..80u32).map(move |c| (r, c)))
            .any(|(r, c)| buf[((r * w + c) * 3) as usize] < 40);
        assert!(dark);
    }
}
