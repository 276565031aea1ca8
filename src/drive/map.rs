//! The town map file format: a line-oriented text file a user can write.
//!
//! ```text
//! # comments start with '#'; blank lines are ignored
//! name town2
//! lane_width 4.0          # metres, one lane per direction
//! sidewalk_width 3.0      # metres of curb/sidewalk beside the road
//! junction_half_size 10.0 # half the side of the junction area
//! node a 0 0              # node <id> <x metres> <y metres>
//! node b 120 0
//! node c 200 90
//! road a b                # a straight two-way road between two nodes, any heading
//! curve b c 25 180 0      # curve <from> <to> <radius> <x> <y> [<x> <y> ...]:
//!                         # through the waypoints, corners rounded with the radius
//! light b 40 0            # light <node> <cycle s> <offset s>: a traffic light
//! phase b a 0 18          # phase <node> <from node> <green from s> <green to s>
//! ```
//!
//! Every node joins two to four roads whose arms leave it at least
//! [`MIN_ARM_ANGLE_DEG`] apart. A node with three or four roads is a
//! junction (T or 4-way) where turn commands are issued; a node with two is a
//! corner (or a joint) that the lane simply follows. [`MapSpec::parse`]
//! rejects a malformed file with [`Error::InvalidFile`] naming the file, the
//! line and the field at fault. Parsing is `O(n log n)` in the file size
//! (hash maps for names, a uniform grid for crossings), and
//! [`MapSpec::load`] reads only regular files of at most [`MAX_MAP_BYTES`].

use std::collections::{HashMap, HashSet};
use std::io::Read;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::centreline::{self, MIN_CONNECTOR_RADIUS};
use super::geometry::{wrap_angle, Segment, Vec2};
use crate::{Error, Result};

/// Largest east-west or north-south span of a town (metres).
pub const MAX_EXTENT_M: f64 = 2000.0;
/// Largest map file [`MapSpec::load`] reads (bytes).
pub const MAX_MAP_BYTES: u64 = 4 << 20;
/// Smallest angle between two roads leaving the same node (degrees).
pub const MIN_ARM_ANGLE_DEG: f64 = 60.0;
/// A connector turning less than this (degrees) is "straight".
pub const STRAIGHT_TOLERANCE_DEG: f64 = 30.0;
/// Amber time after each green (seconds); entering on amber is legal.
pub const AMBER_S: f64 = 3.0;

/// A node of the map: a junction or corner position.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeSpec {
    /// The node's name in the file.
    pub id: String,
    /// Its position in metres.
    pub pos: Vec2,
}

/// The shape of a road: straight (`via` empty) or a waypoint chain.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RoadShape {
    /// Corner radius of the chain (metres; 0 for straight roads).
    pub radius: f64,
    /// Waypoints between the two nodes.
    pub via: Vec<Vec2>,
}

/// The green window of one approach of a traffic light.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PhaseSpec {
    /// The road (index into [`MapSpec::roads`]) the approach comes along.
    pub road: usize,
    /// Green from this second of the cycle ...
    pub green_from_s: f64,
    /// ... to this one (then [`AMBER_S`] of amber, then red).
    pub green_to_s: f64,
}

/// A traffic light at a junction: a cycle, an offset and per-approach phases.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LightSpec {
    /// The junction node.
    pub node: usize,
    /// Cycle length (seconds).
    pub cycle_s: f64,
    /// Offset of the cycle (seconds): at time `t` the cycle is at `(t + offset) mod cycle`.
    pub offset_s: f64,
    /// One phase per approach.
    pub phases: Vec<PhaseSpec>,
}

/// A parsed (not yet built) town map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapSpec {
    /// Town name.
    pub name: String,
    /// Lane width in metres.
    pub lane_width: f64,
    /// Sidewalk width in metres.
    pub sidewalk_width: f64,
    /// Half the side of a junction's area, in metres.
    pub junction_half_size: f64,
    /// Nodes, in file order.
    pub nodes: Vec<NodeSpec>,
    /// Roads as pairs of node indices, in file order.
    pub roads: Vec<(usize, usize)>,
    /// Per road: its shape.
    pub shapes: Vec<RoadShape>,
    /// Per road: its centreline from the first node to the second.
    pub centrelines: Vec<Vec<Segment>>,
    /// Traffic lights.
    pub lights: Vec<LightSpec>,
}

fn bad(path: &Path, line: usize, reason: String) -> Error {
    Error::InvalidFile {
        path: path.to_path_buf(),
        reason: format!("line {line}: {reason}"),
    }
}

fn number(path: &Path, line: usize, field: &str, text: Option<&str>) -> Result<f64> {
    let text = text.ok_or_else(|| bad(path, line, format!("field `{field}` is missing")))?;
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(bad(
            path,
            line,
            format!("field `{field}`: expected a finite number, got `{text}`"),
        )),
    }
}

/// How a connector turning by `theta` radians is classed: -1 right, 0
/// straight, 1 left.
pub fn turn_class(theta: f64) -> i8 {
    let tol = STRAIGHT_TOLERANCE_DEG.to_radians();
    if theta.abs() <= tol {
        0
    } else if theta > 0.0 {
        1
    } else {
        -1
    }
}

struct RoadLine {
    line: usize,
    a: String,
    b: String,
    shape: RoadShape,
}

struct PhaseLine {
    line: usize,
    node: String,
    from: String,
    green: (f64, f64),
}

impl MapSpec {
    /// Reads and parses a map file. Only regular files of at most
    /// [`MAX_MAP_BYTES`] are read (a FIFO or a device is an error, not a hang).
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let io = |source| Error::Io {
            path: path.to_path_buf(),
            source,
        };
        let meta = std::fs::metadata(path).map_err(io)?;
        if !meta.is_file() {
            return Err(Error::InvalidFile {
                path: path.to_path_buf(),
                reason: "not a regular file".into(),
            });
        }
        if meta.len() > MAX_MAP_BYTES {
            return Err(Error::InvalidFile {
                path: path.to_path_buf(),
                reason: format!(
                    "{} bytes; a map file may have at most {MAX_MAP_BYTES}",
                    meta.len()
                ),
            });
        }
        let file = std::fs::File::open(path).map_err(io)?;
        // Checked again on the open handle, in case the path changed.
        if !file.metadata().map_err(io)?.is_file() {
            return Err(Error::InvalidFile {
                path: path.to_path_buf(),
                reason: "not a regular file".into(),
            });
        }
        let mut bytes = Vec::new();
        file.take(MAX_MAP_BYTES + 1)
            .read_to_end(&mut bytes)
            .map_err(io)?;
        if bytes.len() as u64 > MAX_MAP_BYTES {
            return Err(Error::InvalidFile {
                path: path.to_path_buf(),
                reason: format!("longer than {MAX_MAP_BYTES} bytes"),
            });
        }
        let text = String::from_utf8(bytes).map_err(|_| Error::InvalidFile {
            path: path.to_path_buf(),
            reason: "not UTF-8 text".into(),
        })?;
        Self::parse(&text, path)
    }

    /// Parses map text; `path` only names the source in error messages.
    pub fn parse(text: &str, path: impl AsRef<Path>) -> Result<Self> {
        let path: PathBuf = path.as_ref().to_path_buf();
        let path = path.as_path();
        let mut name = None;
        let mut lane_width = 4.0;
        let mut sidewalk_width = 3.0;
        let mut junction_half_size = 10.0;
        let mut nodes: Vec<NodeSpec> = Vec::new();
        let mut node_lines: Vec<usize> = Vec::new();
        let mut node_index: HashMap<String, usize> = HashMap::new();
        let mut road_lines: Vec<RoadLine> = Vec::new();
        let mut light_lines: Vec<(usize, String, f64, f64)> = Vec::new();
        let mut phase_lines: Vec<PhaseLine> = Vec::new();
        for (index, raw) in text.lines().enumerate() {
            let line = index + 1;
            let content = raw.split('#').next().unwrap_or("").trim();
            if content.is_empty() {
                continue;
            }
            let mut words = content.split_whitespace();
            let key = words.next().unwrap_or("");
            let mut word = |field: &str, of: &str| {
                words
                    .next()
                    .map(str::to_string)
                    .ok_or_else(|| bad(path, line, format!("field `{field}` of {of} is missing")))
            };
            match key {
                "name" => name = Some(word("name", "name")?),
                "lane_width" => {
                    lane_width = number(
                        path,
                        line,
                        "lane_width",
                        Some(&word("lane_width", "lane_width")?),
                    )?
                }
                "sidewalk_width" => {
                    sidewalk_width = number(
                        path,
                        line,
                        "sidewalk_width",
                        Some(&word("sidewalk_width", "sidewalk_width")?),
                    )?
                }
                "junction_half_size" => {
                    junction_half_size = number(
                        path,
                        line,
                        "junction_half_size",
                        Some(&word("junction_half_size", "junction_half_size")?),
                    )?
                }
                "node" => {
                    let id = word("id", "node")?;
                    if node_index.contains_key(&id) {
                        return Err(bad(
                            path,
                            line,
                            format!("field `id`: duplicate node `{id}`"),
                        ));
                    }
                    let x = number(path, line, "x", words.next())?;
                    let y = number(path, line, "y", words.next())?;
                    node_index.insert(id.clone(), nodes.len());
                    node_lines.push(line);
                    nodes.push(NodeSpec {
                        id,
                        pos: Vec2::new(x, y),
                    });
                }
                "road" => {
                    let a = word("from", "road")?;
                    let b = word("to", "road")?;
                    road_lines.push(RoadLine {
                        line,
                        a,
                        b,
                        shape: RoadShape::default(),
                    });
                }
                "curve" => {
                    let a = word("from", "curve")?;
                    let b = word("to", "curve")?;
                    let radius = number(path, line, "radius", words.next())?;
                    let mut via = Vec::new();
                    loop {
                        let k = via.len() + 1;
                        let Some(x) = words.next() else { break };
                        let x = number(path, line, &format!("x{k}"), Some(x))?;
                        let y = number(path, line, &format!("y{k}"), words.next())?;
                        via.push(Vec2::new(x, y));
                    }
                    if via.is_empty() {
                        return Err(bad(
                            path,
                            line,
                            "field `x1` of curve is missing (a curve needs at least one waypoint)"
                                .into(),
                        ));
                    }
                    road_lines.push(RoadLine {
                        line,
                        a,
                        b,
                        shape: RoadShape { radius, via },
                    });
                }
                "light" => {
                    let node = word("node", "light")?;
                    let cycle = number(path, line, "cycle", words.next())?;
                    let offset = number(path, line, "offset", words.next())?;
                    light_lines.push((line, node, cycle, offset));
                }
                "phase" => {
                    let node = word("node", "phase")?;
                    let from = word("from", "phase")?;
                    let g0 = number(path, line, "green_from", words.next())?;
                    let g1 = number(path, line, "green_to", words.next())?;
                    phase_lines.push(PhaseLine {
                        line,
                        node,
                        from,
                        green: (g0, g1),
                    });
                }
                other => {
                    return Err(bad(path, line, format!("unknown keyword `{other}`")));
                }
            }
            if let Some(extra) = words.next() {
                return Err(bad(path, line, format!("unexpected extra field `{extra}`")));
            }
        }
        let name = name.ok_or_else(|| Error::InvalidFile {
            path: path.to_path_buf(),
            reason: "field `name` is missing (add a line `name <town>`)".into(),
        })?;
        let check = |field: &str, v: f64, lo: f64, hi: f64| -> Result<()> {
            if (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(Error::InvalidFile {
                    path: path.to_path_buf(),
                    reason: format!("field `{field}` = {v}: must lie in [{lo}, {hi}]"),
                })
            }
        };
        check("lane_width", lane_width, 2.5, 6.0)?;
        check("sidewalk_width", sidewalk_width, 0.5, 10.0)?;
        check(
            "junction_half_size",
            junction_half_size,
            lane_width * 1.5 + 1.0,
            30.0,
        )?;
        let w = lane_width;
        let j = junction_half_size;
        // The town's extent bounds the raster (0.25 m cells): check it before
        // any geometry is built.
        let (mut lo, mut hi) = (Vec2::new(f64::MAX, f64::MAX), Vec2::new(f64::MIN, f64::MIN));
        let points = nodes
            .iter()
            .map(|n| n.pos)
            .chain(road_lines.iter().flat_map(|r| r.shape.via.iter().copied()));
        for p in points {
            lo = Vec2::new(lo.x.min(p.x), lo.y.min(p.y));
            hi = Vec2::new(hi.x.max(p.x), hi.y.max(p.y));
        }
        if hi.x - lo.x > MAX_EXTENT_M || hi.y - lo.y > MAX_EXTENT_M {
            return Err(Error::InvalidFile {
                path: path.to_path_buf(),
                reason: format!(
                    "nodes and waypoints span {:.0} m x {:.0} m; a town may span at most {MAX_EXTENT_M} m each way",
                    hi.x - lo.x,
                    hi.y - lo.y
                ),
            });
        }
        let min_radius = 2.0 * w + sidewalk_width;
        let mut roads: Vec<(usize, usize)> = Vec::new();
        let mut shapes = Vec::new();
        let mut centrelines: Vec<Vec<Segment>> = Vec::new();
        let mut pairs: HashSet<(usize, usize)> = HashSet::new();
        // Per node: (heading of the arm leaving it, road).
        let mut spokes: Vec<Vec<(f64, usize)>> = vec![Vec::new(); nodes.len()];
        let mut lines = Vec::new();
        for r in road_lines {
            let line = r.line;
            let (a, b) = (&r.a, &r.b);
            let find = |id: &str, field: &str| {
                node_index
                    .get(id)
                    .copied()
                    .ok_or_else(|| bad(path, line, format!("field `{field}`: unknown node `{id}`")))
            };
            let (ia, ib) = (find(a, "from")?, find(b, "to")?);
            if ia == ib {
                return Err(bad(
                    path,
                    line,
                    "field `to`: a road must join two nodes".into(),
                ));
            }
            if !pairs.insert((ia.min(ib), ia.max(ib))) {
                return Err(bad(
                    path,
                    line,
                    format!("field `to`: duplicate road {a}-{b}"),
                ));
            }
            if !r.shape.via.is_empty() && !(min_radius..=1000.0).contains(&r.shape.radius) {
                return Err(bad(
                    path,
                    line,
                    format!(
                        "field `radius` = {}: must lie in [{min_radius}, 1000] (2 lane widths + sidewalk)",
                        r.shape.radius
                    ),
                ));
            }
            let mut pts = Vec::with_capacity(r.shape.via.len() + 2);
            pts.push(nodes[ia].pos);
            pts.extend(r.shape.via.iter().copied());
            pts.push(nodes[ib].pos);
            let field = if r.shape.via.is_empty() { "to" } else { "x1" };
            let pieces = centreline::chain(&pts, r.shape.radius)
                .map_err(|e| bad(path, line, format!("field `{field}`: road {a}-{b}: {e}")))?;
            let first = pieces[0].length();
            let last = pieces[pieces.len() - 1].length();
            if pieces.len() == 1 {
                let min_len = 2.0 * j + 10.0;
                if first < min_len {
                    return Err(bad(
                        path,
                        line,
                        format!("field `to`: road {a}-{b} is {first:.1} m long, shorter than {min_len:.1} m (two junction areas + 10 m)"),
                    ));
                }
            } else {
                let min_leg = j + 5.0;
                for (len, at, field) in [(first, a, "x1"), (last, b, "to")] {
                    if len < min_leg {
                        return Err(bad(
                            path,
                            line,
                            format!("field `{field}`: road {a}-{b} runs straight only {len:.1} m from node `{at}`; it needs {min_leg:.1} m (the junction area + 5 m) before its first bend"),
                        ));
                    }
                }
            }
            let ha = pieces[0].heading(0.0);
            let last_piece = &pieces[pieces.len() - 1];
            let hb = wrap_angle(last_piece.heading(last_piece.length()) + std::f64::consts::PI);
            let min_arm = MIN_ARM_ANGLE_DEG.to_radians();
            for (n, h) in [(ia, ha), (ib, hb)] {
                for &(h2, other) in &spokes[n] {
                    if wrap_angle(h - h2).abs() < min_arm - 1e-9 {
                        let (x, y) = roads[other];
                        return Err(bad(
                            path,
                            line,
                            format!(
                                "field `to`: road {a}-{b} overlaps road {}-{} (they leave node `{}` less than {MIN_ARM_ANGLE_DEG}° apart)",
                                nodes[x].id, nodes[y].id, nodes[n].id
                            ),
                        ));
                    }
                }
                if spokes[n].len() >= 4 {
                    return Err(bad(
                        path,
                        line,
                        format!(
                            "field `to`: node `{}` would join more than 4 roads",
                            nodes[n].id
                        ),
                    ));
                }
                spokes[n].push((h, roads.len()));
            }
            roads.push((ia, ib));
            shapes.push(r.shape);
            centrelines.push(pieces);
            lines.push(line);
        }
        if roads.is_empty() {
            return Err(Error::InvalidFile {
                path: path.to_path_buf(),
                reason: "the map has no roads".into(),
            });
        }
        for (i, node) in nodes.iter().enumerate() {
            let degree = spokes[i].len();
            if degree < 2 {
                return Err(bad(
                    path,
                    node_lines[i],
                    format!(
                        "field `id`: node `{}` joins {degree} road(s); every node needs 2 to 4 (no dead ends)",
                        node.id
                    ),
                ));
            }
            // From each arm, the other arms are reached by distinct turns,
            // on arcs wide enough to drive.
            for &(h_in, r_in) in &spokes[i] {
                let mut seen = [None; 3];
                for &(h_out, r_out) in &spokes[i] {
                    if r_out == r_in {
                        continue;
                    }
                    let theta = wrap_angle(h_out - (h_in + std::f64::consts::PI));
                    let class = turn_class(theta);
                    let names = |r: usize| {
                        let (x, y) = roads[r];
                        format!("{}-{}", nodes[x].id, nodes[y].id)
                    };
                    if let Some(prev) = seen[(class + 1) as usize] {
                        return Err(bad(
                            path,
                            node_lines[i],
                            format!(
                                "field `id`: at node `{}`, roads {} and {} are both a {} turn from road {}",
                                node.id,
                                names(prev),
                                names(r_out),
                                ["right", "straight", "left"][(class + 1) as usize],
                                names(r_in)
                            ),
                        ));
                    }
                    seen[(class + 1) as usize] = Some(r_out);
                    let seg = centreline::connector(node.pos, h_in, h_out, j, w);
                    if let Segment::Arc { radius, .. } = seg {
                        if radius < MIN_CONNECTOR_RADIUS {
                            return Err(bad(
                                path,
                                node_lines[i],
                                format!(
                                    "field `id`: at node `{}` the turn from road {} to road {} needs an arc of {radius:.1} m, tighter than {MIN_CONNECTOR_RADIUS} m (raise junction_half_size or widen the angle)",
                                    node.id, names(r_in), names(r_out)
                                ),
                            ));
                        }
                    }
                }
            }
        }
        check_crossings(path, &nodes, &roads, &centrelines, &lines, w, j)?;
        let lights = build_lights(path, &node_index, &spokes, &roads, light_lines, phase_lines)?;
        Ok(MapSpec {
            name,
            lane_width,
            sidewalk_width,
            junction_half_size,
            nodes,
            roads,
            shapes,
            centrelines,
            lights,
        })
    }
}

fn build_lights(
    path: &Path,
    node_index: &HashMap<String, usize>,
    spokes: &[Vec<(f64, usize)>],
    roads: &[(usize, usize)],
    light_lines: Vec<(usize, String, f64, f64)>,
    phase_lines: Vec<PhaseLine>,
) -> Result<Vec<LightSpec>> {
    let mut lights: Vec<LightSpec> = Vec::new();
    let mut light_of: HashMap<usize, usize> = HashMap::new();
    let mut light_line = Vec::new();
    for (line, node, cycle, offset) in light_lines {
        let n = *node_index
            .get(&node)
            .ok_or_else(|| bad(path, line, format!("field `node`: unknown node `{node}`")))?;
        if spokes[n].len() < 3 {
            return Err(bad(
                path,
                line,
                format!(
                    "field `node`: node `{node}` is not a junction (it joins fewer than 3 roads)"
                ),
            ));
        }
        if light_of.contains_key(&n) {
            return Err(bad(
                path,
                line,
                format!("field `node`: node `{node}` already has a light"),
            ));
        }
        if !(10.0..=300.0).contains(&cycle) {
            return Err(bad(
                path,
                line,
                format!("field `cycle` = {cycle}: must lie in [10, 300] seconds"),
            ));
        }
        if !(0.0..cycle).contains(&offset) {
            return Err(bad(
                path,
                line,
                format!("field `offset` = {offset}: must lie in [0, cycle)"),
            ));
        }
        light_of.insert(n, lights.len());
        light_line.push(line);
        lights.push(LightSpec {
            node: n,
            cycle_s: cycle,
            offset_s: offset,
            phases: Vec::new(),
        });
    }
    for p in phase_lines {
        let line = p.line;
        let n = *node_index.get(&p.node).ok_or_else(|| {
            bad(
                path,
                line,
                format!("field `node`: unknown node `{}`", p.node),
            )
        })?;
        let &li = light_of.get(&n).ok_or_else(|| {
            bad(
                path,
                line,
                format!("field `node`: node `{}` has no `light` line", p.node),
            )
        })?;
        let from = *node_index.get(&p.from).ok_or_else(|| {
            bad(
                path,
                line,
                format!("field `from`: unknown node `{}`", p.from),
            )
        })?;
        let road = spokes[n]
            .iter()
            .map(|&(_, r)| r)
            .find(|&r| roads[r] == (from, n) || roads[r] == (n, from))
            .ok_or_else(|| {
                bad(
                    path,
                    line,
                    format!("field `from`: no road joins `{}` to `{}`", p.from, p.node),
                )
            })?;
        let cycle = lights[li].cycle_s;
        let (g0, g1) = p.green;
        if !(0.0..cycle).contains(&g0) {
            return Err(bad(
                path,
                line,
                format!("field `green_from` = {g0}: must lie in [0, cycle = {cycle})"),
            ));
        }
        if !(g1 > g0 && g1 + AMBER_S <= g0 + cycle && g1 - g0 >= 5.0) {
            return Err(bad(
                path,
                line,
                format!("field `green_to` = {g1}: need green_from + 5 <= green_to <= green_from + cycle - {AMBER_S} (amber)"),
            ));
        }
        if lights[li].phases.iter().any(|q| q.road == road) {
            return Err(bad(
                path,
                line,
                format!(
                    "field `from`: approach from `{}` already has a phase",
                    p.from
                ),
            ));
        }
        lights[li].phases.push(PhaseSpec {
            road,
            green_from_s: g0,
            green_to_s: g1,
        });
    }
    for (li, light) in lights.iter().enumerate() {
        if light.phases.len() != spokes[light.node].len() {
            return Err(bad(
                path,
                light_line[li],
                format!(
                    "field `node`: the light has {} phase line(s) but the junction has {} approaches (one `phase` per approach)",
                    light.phases.len(),
                    spokes[light.node].len()
                ),
            ));
        }
    }
    Ok(lights)
}

/// Rejects roads that cross, or come closer than two lane widths, away from
/// a node they share. Uses a uniform grid over centreline samples, so the
/// cost grows with the total road length, not its square.
fn check_crossings(
    path: &Path,
    nodes: &[NodeSpec],
    roads: &[(usize, usize)],
    centrelines: &[Vec<Segment>],
    lines: &[usize],
    w: f64,
    j: f64,
) -> Result<()> {
    const CELL: f64 = 25.0;
    let clearance = 2.0 * w;
    // Short chords along every road.
    let mut chords: Vec<(usize, Vec2, Vec2)> = Vec::new();
    for (r, pieces) in centrelines.iter().enumerate() {
        let pts = centreline::sample(pieces, 2.0);
        for k in 0..pts.len() - 1 {
            chords.push((r, pts[k], pts[k + 1]));
        }
    }
    let key = |p: Vec2| ((p.x / CELL).floor() as i64, (p.y / CELL).floor() as i64);
    let mut grid: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    for (i, &(_, p, q)) in chords.iter().enumerate() {
        let lo = key(Vec2::new(
            p.x.min(q.x) - clearance,
            p.y.min(q.y) - clearance,
        ));
        let hi = key(Vec2::new(
            p.x.max(q.x) + clearance,
            p.y.max(q.y) + clearance,
        ));
        for x in lo.0..=hi.0 {
            for y in lo.1..=hi.1 {
                grid.entry((x, y)).or_default().push(i);
            }
        }
    }
    let near_shared = |a: usize, b: usize, p: Vec2| {
        let (a0, a1) = roads[a];
        let (b0, b1) = roads[b];
        [a0, a1]
            .into_iter()
            .filter(|n| *n == b0 || *n == b1)
            .any(|n| (nodes[n].pos - p).norm() < 3.0 * j)
    };
    let name = |r: usize| format!("{}-{}", nodes[roads[r].0].id, nodes[roads[r].1].id);
    let mut keys: Vec<&(i64, i64)> = grid.keys().collect();
    keys.sort_unstable();
    for k in keys {
        let list = &grid[k];
        for (x, &ci) in list.iter().enumerate() {
            for &cj in &list[x + 1..] {
                let (ra, p1, p2) = chords[ci];
                let (rb, q1, q2) = chords[cj];
                if ra == rb {
                    continue;
                }
                let crossing = crosses(p1, p2, q1, q2);
                let close = seg_distance(p1, p2, q1, q2) < clearance;
                if (crossing || close)
                    && !near_shared(ra, rb, p1)
                    && !near_shared(ra, rb, p2)
                    && !near_shared(ra, rb, q1)
                    && !near_shared(ra, rb, q2)
                {
                    let (first, second) = if lines[ra] < lines[rb] {
                        (ra, rb)
                    } else {
                        (rb, ra)
                    };
                    let what = if crossing {
                        "crosses".to_string()
                    } else {
                        format!("comes within {clearance} m of")
                    };
                    return Err(bad(
                        path,
                        lines[second],
                        format!(
                            "field `to`: road {} {what} road {} away from a node (roads cross only at nodes)",
                            name(second),
                            name(first)
                        ),
                    ));
                }
            }
        }
    }
    Ok(())
}

/// Whether two segments intersect at a point interior to both.
fn crosses(a: Vec2, b: Vec2, c: Vec2, d: Vec2) -> bool {
    let r = b - a;
    let s = d - c;
    let denom = r.cross(s);
    if denom.abs() < 1e-12 {
        return false;
    }
    let t = (c - a).cross(s) / denom;
    let u = (c - a).cross(r) / denom;
    let eps = 1e-6;
    t > eps && t < 1.0 - eps && u > eps && u < 1.0 - eps
}

fn point_seg(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    let d = b - a;
    let t = ((p - a).dot(d) / d.norm2().max(1e-12)).clamp(0.0, 1.0);
    (a + d * t - p).norm()
}

fn seg_distance(a: Vec2, b: Vec2, c: Vec2, d: Vec2) -> f64 {
    if crosses(a, b, c, d) {
        return 0.0;
    }
    point_seg(a, c, d)
        .min(point_seg(b, c, d))
        .min(point_seg(c, a, b))
        .min(point_seg(d, a, b))
}

#[cfg(test)]
mod tests {
    use super::*;

    const SQUARE: &str = "name sq\nnode a 0 0\nnode b 100 0\nnode c 100 100\nnode d 0 100\nroad a b\nroad b c\nroad c d\nroad d a\n";

    #[test]
    fn parses_a_square() {
        let m = MapSpec::parse(SQUARE, "sq.map").unwrap();
        assert_eq!(m.nodes.len(), 4);
        assert_eq!(m.roads.len(), 4);
        assert_eq!(m.lane_width, 4.0);
    }

    #[test]
    fn errors_name_line_and_field() {
        let text = SQUARE.replace("node b 100 0", "node b 1O0 0");
        let e = MapSpec::parse(&text, "sq.map").unwrap_err().to_string();
        assert!(
            e.contains("line 3") && e.contains("`x`") && e.contains("1O0"),
            "{e}"
        );
        let text = SQUARE.replace("road c d", "road c e");
        let e = MapSpec::parse(&text, "sq.map").unwrap_err().to_string();
        assert!(
            e.contains("line 8") && e.contains("unknown node `e`"),
            "{e}"
        );
        let text = SQUARE.replace("road d a\n", "");
        let e = MapSpec::parse(&text, "sq.map").unwrap_err().to_string();
        assert!(e.contains("node `a`") || e.contains("node `d`"), "{e}");
        let text = format!("{SQUARE}bogus 1\n");
        let e = MapSpec::parse(&text, "sq.map").unwrap_err().to_string();
        assert!(e.contains("line 10") && e.contains("bogus"), "{e}");
        let text = SQUARE.replace("100", "5000");
        let e = MapSpec::parse(&text, "sq.map").unwrap_err().to_string();
        assert!(e.contains("at most"), "{e}");
    }

    #[test]
    fn curved_and_angled_roads_parse() {
        // A rhombus-like loop with one curved side and non-90° corners.
        let text = "name k\nnode a 0 0\nnode b 120 0\nnode c 170 110\nroad a b\nroad b c\ncurve c a 30 40 160\n";
        let m = MapSpec::parse(text, "k.map").unwrap();
        assert_eq!(m.centrelines[2].len(), 3);
        assert!(m.centrelines[1].len() == 1);
    }

    #[test]
    fn malformed_curve_and_light_lines_name_file_line_and_field() {
        let base = "name k\nnode a 0 0\nnode b 120 0\nnode c 170 110\nroad a b\nroad b c\n";
        let cases = [
            ("curve c a 30 40\n", "line 7", "`y1`"),
            ("curve c a x 40 160\n", "line 7", "`radius`"),
            ("curve c a 3 40 160\n", "line 7", "`radius`"),
            ("curve c a 30\n", "line 7", "`x1`"),
            ("curve c a 30 40 160 41 161\n", "line 7", "`x1`"),
            ("curve c a 30 40 160\nlight a 40 0\n", "line 8", "`node`"),
            (
                "curve c a 30 40 160\nlight q 40 0\n",
                "line 8",
                "unknown node",
            ),
            (
                "curve c a 30 40 160\nphase a b 0 10\n",
                "line 8",
                "no `light`",
            ),
        ];
        for (tail, line, field) in cases {
            let text = format!("{base}{tail}");
            let e = MapSpec::parse(&text, "k.map").unwrap_err().to_string();
            assert!(
                e.contains("k.map") && e.contains(line) && e.contains(field),
                "{tail:?}: {e}"
            );
        }
        // Lights on a T junction.
        let t = "name t\nnode a 0 0\nnode b 100 0\nnode c 200 0\nnode d 100 100\nnode e 0 100\nnode f 200 100\nroad a b\nroad b c\nroad b d\nroad a e\nroad e d\nroad d f\nroad f c\n";
        let lit = format!("{t}light b 40 5\nphase b a 0 15\nphase b c 0 15\nphase b d 20 35\n");
        let m = MapSpec::parse(&lit, "t.map").unwrap();
        assert_eq!(m.lights[0].phases.len(), 3);
        for (tail, line, field) in [
            ("light b 4 5\n", "line 15", "`cycle`"),
            ("light b 40 50\n", "line 15", "`offset`"),
            ("light b 40 5\nphase b a 0 39\n", "line 16", "`green_to`"),
            (
                "light b 40 5\nphase b a 0 15\nphase b a 20 30\n",
                "line 17",
                "`from`",
            ),
            ("light b 40 5\nphase b e 0 15\n", "line 16", "`from`"),
            (
                "light b 40 5\nphase b a 0 15\n",
                "line 15",
                "one `phase` per approach",
            ),
        ] {
            let text = format!("{t}{tail}");
            let e = MapSpec::parse(&text, "t.map").unwrap_err().to_string();
            assert!(
                e.contains("t.map") && e.contains(line) && e.contains(field),
                "{tail:?}: {e}"
            );
        }
    }

    proptest::proptest! {
        /// The generator of the map fuzz target, as a property: well-formed
        /// lines with hostile numbers give a town or an error, never a panic.
        #[test]
        fn generated_maps_never_panic(data in proptest::collection::vec(0u8..=255, 0..120)) {
            let num = |b: u8| -> String {
                match b % 8 {
                    0 => "nan".into(),
                    1 => "-1e308".into(),
                    2 => format!("{}", f64::from(b) * 7.3 - 900.0),
                    _ => format!("{}", (u32::from(b) * 37) % 600),
                }
            };
            let mut text = String::from("name fuzz\n");
            for chunk in data.chunks(6) {
                let b = |i: usize| chunk.get(i).copied().unwrap_or(0);
                let id = |i: usize| format!("n{}", b(i) % 12);
                let line = match b(0) % 6 {
                    0 | 1 => format!("node {} {} {}", id(1), num(b(2)), num(b(3))),
                    2 => format!("road {} {}", id(1), id(2)),
                    3 => format!("curve {} {} {} {} {} {} {}", id(1), id(2), num(b(3)), num(b(4)), num(b(5)), num(b(3) ^ b(4)), num(b(5) ^ b(1))),
                    4 => format!("light {} {} {}", id(1), num(b(2)), num(b(3))),
                    _ => format!("phase {} {} {} {}", id(1), id(2), num(b(3)), num(b(4))),
                };
                text.push_str(&line);
                text.push('\n');
            }
            if let Ok(spec) = MapSpec::parse(&text, "gen.map") {
                let _ = crate::drive::Town::build(&spec);
            }
        }
    }

    #[cfg(unix)]
    #[test]
    fn only_regular_files_of_bounded_size_are_read() {
        let e = MapSpec::load("/dev/zero").unwrap_err().to_string();
        assert!(e.contains("not a regular file"), "{e}");
        let dir = std::env::temp_dir().join(format!("uail_map_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = MapSpec::load(&dir).unwrap_err().to_string();
        assert!(e.contains("not a regular file"), "{e}");
        let big = dir.join("big.map");
        let f = std::fs::File::create(&big).unwrap();
        f.set_len(MAX_MAP_BYTES + 1).unwrap();
        let e = MapSpec::load(&big).unwrap_err().to_string();
        assert!(e.contains("at most"), "{e}");
        let fifo = dir.join("fifo.map");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status();
        if made.is_ok_and(|s| s.success()) {
            let e = MapSpec::load(&fifo).unwrap_err().to_string();
            assert!(e.contains("not a regular file"), "{e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn parsing_many_roads_stays_fast_enough() {
        // A 40 x 40 grid (1600 nodes, 3120 roads) parses: the overlap and
        // crossing checks are not quadratic in the road count.
        let mut text = String::from("name grid\n");
        for y in 0..40 {
            for x in 0..40 {
                text.push_str(&format!("node n{x}_{y} {} {}\n", x * 50, y * 50));
            }
        }
        for y in 0..40 {
            for x in 0..40 {
                if x + 1 < 40 {
                    text.push_str(&format!("road n{x}_{y} n{}_{y}\n", x + 1));
                }
                if y + 1 < 40 {
                    text.push_str(&format!("road n{x}_{y} n{x}_{}\n", y + 1));
                }
            }
        }
        let m = MapSpec::parse(&text, "grid.map").unwrap();
        assert_eq!(m.roads.len(), 2 * 40 * 39);
    }

    #[test]
    fn crossing_roads_are_rejected() {
        // Two squares overlapping by a quarter: their sides cross.
        let text = "name x\nnode a 0 0\nnode b 100 0\nnode c 100 100\nnode d 0 100\nnode e 50 50\nnode f 150 50\nnode g 150 150\nnode h 50 150\nroad a b\nroad b c\nroad c d\nroad d a\nroad e f\nroad f g\nroad g h\nroad h e\n";
        let e = MapSpec::parse(text, "x.map").unwrap_err().to_string();
        assert!(e.contains("x.map") && e.contains("crosses"), "{e}");
        // A road passing close beside another is rejected too.
        let text = "name y\nnode a 0 0\nnode b 100 0\nnode c 100 100\nnode d 0 100\nroad a b\nroad b c\nroad c d\nroad d a\nnode e 20 5\nnode f 80 5\nnode g 80 60\nnode h 20 60\nroad e f\nroad f g\nroad g h\nroad h e\n";
        let e = MapSpec::parse(text, "y.map").unwrap_err().to_string();
        assert!(e.contains("comes within"), "{e}");
    }
}
