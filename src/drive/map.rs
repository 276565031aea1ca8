//! The town map file format: a line-oriented text file a user can write.
//!
//! ```text
//! # comments start with '#'; blank lines are ignored
//! name town2
//! lane_width 4.0          # metres, one lane per direction
//! sidewalk_width 3.0      # metres of curb/sidewalk beside the road
//! junction_half_size 10.0 # half the side of the square junction area
//! node a 0 0              # node <id> <x metres> <y metres>
//! node b 120 0
//! road a b                # a two-way road between two nodes
//! ```
//!
//! Roads are straight and axis-aligned (east-west or north-south); every node
//! joins two to four roads, in different directions. A node with three or four
//! roads is a junction (T or 4-way) where turn commands are issued; a node
//! with two is a corner (or a straight joint) that the lane simply follows.
//! [`MapSpec::parse`] rejects a malformed file with [`Error::InvalidFile`]
//! naming the line and the field at fault.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::geometry::Vec2;
use crate::{Error, Result};

/// Largest east-west or north-south span of a town's nodes (metres).
pub const MAX_EXTENT_M: f64 = 2000.0;

/// A node of the map: a junction or corner position.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeSpec {
    /// The node's name in the file.
    pub id: String,
    /// Its position in metres.
    pub pos: Vec2,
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
    /// Half the side of a junction's square area, in metres.
    pub junction_half_size: f64,
    /// Nodes, in file order.
    pub nodes: Vec<NodeSpec>,
    /// Roads as pairs of node indices, in file order.
    pub roads: Vec<(usize, usize)>,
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

impl MapSpec {
    /// Reads and parses a map file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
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
        let mut road_lines: Vec<(usize, String, String)> = Vec::new();
        for (index, raw) in text.lines().enumerate() {
            let line = index + 1;
            let content = raw.split('#').next().unwrap_or("").trim();
            if content.is_empty() {
                continue;
            }
            let mut words = content.split_whitespace();
            let key = words.next().unwrap_or("");
            match key {
                "name" => {
                    let value = words
                        .next()
                        .ok_or_else(|| bad(path, line, "field `name` is missing".into()))?;
                    name = Some(value.to_string());
                }
                "lane_width" => lane_width = number(path, line, "lane_width", words.next())?,
                "sidewalk_width" => {
                    sidewalk_width = number(path, line, "sidewalk_width", words.next())?
                }
                "junction_half_size" => {
                    junction_half_size = number(path, line, "junction_half_size", words.next())?
                }
                "node" => {
                    let id = words
                        .next()
                        .ok_or_else(|| bad(path, line, "field `id` of node is missing".into()))?;
                    if nodes.iter().any(|n| n.id == id) {
                        return Err(bad(
                            path,
                            line,
                            format!("field `id`: duplicate node `{id}`"),
                        ));
                    }
                    let x = number(path, line, "x", words.next())?;
                    let y = number(path, line, "y", words.next())?;
                    nodes.push(NodeSpec {
                        id: id.to_string(),
                        pos: Vec2::new(x, y),
                    });
                }
                "road" => {
                    let a = words
                        .next()
                        .ok_or_else(|| bad(path, line, "field `from` of road is missing".into()))?;
                    let b = words
                        .next()
                        .ok_or_else(|| bad(path, line, "field `to` of road is missing".into()))?;
                    road_lines.push((line, a.to_string(), b.to_string()));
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
        let mut roads = Vec::new();
        for (line, a, b) in road_lines {
            let find = |id: &str, field: &str| {
                nodes
                    .iter()
                    .position(|n| n.id == id)
                    .ok_or_else(|| bad(path, line, format!("field `{field}`: unknown node `{id}`")))
            };
            let (ia, ib) = (find(&a, "from")?, find(&b, "to")?);
            if ia == ib {
                return Err(bad(
                    path,
                    line,
                    "field `to`: a road must join two nodes".into(),
                ));
            }
            let d = nodes[ib].pos - nodes[ia].pos;
            if d.x.abs() > 1e-9 && d.y.abs() > 1e-9 {
                return Err(bad(
                    path,
                    line,
                    format!(
                        "field `to`: road {a}-{b} is not axis-aligned (east-west or north-south)"
                    ),
                ));
            }
            let min_len = 2.0 * junction_half_size + 10.0;
            if d.norm() < min_len {
                return Err(bad(
                    path,
                    line,
                    format!("field `to`: road {a}-{b} is {:.1} m long, shorter than {min_len:.1} m (two junction areas + 10 m)", d.norm()),
                ));
            }
            if roads
                .iter()
                .any(|&(x, y)| (x, y) == (ia, ib) || (x, y) == (ib, ia))
            {
                return Err(bad(
                    path,
                    line,
                    format!("field `to`: duplicate road {a}-{b}"),
                ));
            }
            // Two roads leaving a node in the same direction would overlap.
            for &(x, y) in &roads {
                for (n, other) in [(ia, ib), (ib, ia)] {
                    let far = if x == n {
                        Some(y)
                    } else if y == n {
                        Some(x)
                    } else {
                        None
                    };
                    if let Some(far) = far {
                        let d1 = nodes[other].pos - nodes[n].pos;
                        let d2 = nodes[far].pos - nodes[n].pos;
                        if d1.dot(d2) > 0.0 && d1.cross(d2).abs() < 1e-9 {
                            return Err(bad(
                                path,
                                line,
                                format!(
                                    "field `to`: road {a}-{b} overlaps road {}-{}",
                                    nodes[x].id, nodes[y].id
                                ),
                            ));
                        }
                    }
                }
            }
            roads.push((ia, ib));
        }
        // Crossing roads must meet at a node.
        for (i, &(a, b)) in roads.iter().enumerate() {
            for &(c, d) in &roads[i + 1..] {
                if crosses(nodes[a].pos, nodes[b].pos, nodes[c].pos, nodes[d].pos) {
                    return Err(Error::InvalidFile {
                        path: path.to_path_buf(),
                        reason: format!(
                            "roads {}-{} and {}-{} cross without a node",
                            nodes[a].id, nodes[b].id, nodes[c].id, nodes[d].id
                        ),
                    });
                }
            }
        }
        for (i, node) in nodes.iter().enumerate() {
            let degree = roads.iter().filter(|&&(a, b)| a == i || b == i).count();
            if degree < 2 {
                return Err(Error::InvalidFile {
                    path: path.to_path_buf(),
                    reason: format!(
                        "node `{}` joins {degree} road(s); every node needs 2 to 4 (no dead ends)",
                        node.id
                    ),
                });
            }
        }
        // The ground raster has 0.25 m cells: bound the town's extent.
        let (mut lo, mut hi) = (Vec2::new(f64::MAX, f64::MAX), Vec2::new(f64::MIN, f64::MIN));
        for n in &nodes {
            lo = Vec2::new(lo.x.min(n.pos.x), lo.y.min(n.pos.y));
            hi = Vec2::new(hi.x.max(n.pos.x), hi.y.max(n.pos.y));
        }
        if hi.x - lo.x > MAX_EXTENT_M || hi.y - lo.y > MAX_EXTENT_M {
            return Err(Error::InvalidFile {
                path: path.to_path_buf(),
                reason: format!(
                    "nodes span {:.0} m x {:.0} m; a town may span at most {MAX_EXTENT_M} m each way",
                    hi.x - lo.x,
                    hi.y - lo.y
                ),
            });
        }
        if roads.is_empty() {
            return Err(Error::InvalidFile {
                path: path.to_path_buf(),
                reason: "the map has no roads".into(),
            });
        }
        Ok(MapSpec {
            name,
            lane_width,
            sidewalk_width,
            junction_half_size,
            nodes,
            roads,
        })
    }
}

/// Whether two axis-aligned segments intersect at a point interior to both.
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
        let text = SQUARE.replace("node c 100 100", "node c 90 100");
        assert!(MapSpec::parse(&text, "sq.map").is_err());
        let text = SQUARE.replace("100", "5000");
        let e = MapSpec::parse(&text, "sq.map").unwrap_err().to_string();
        assert!(e.contains("at most"), "{e}");
    }
}
