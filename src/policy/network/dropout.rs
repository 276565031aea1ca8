//! Always-on dropout masks drawn from a caller-seeded generator.

use rand::Rng;

use super::check_rate;
use crate::rng::UailRng;
use crate::Result;

/// Where dropout acts and how hard: one rule per site (a layer's output).
///
/// Masks are inverted dropout: a kept unit is scaled by `1 / (1 - p)` so the
/// deterministic pass (no mask) matches the masks' expectation. Each unit's
/// keep decision compares one byte of the generator with `p` — the generator
/// is the sampling pass's largest cost, so a byte rather than a word — hence
/// rates are quantised to multiples of 1/256 (0.5 stays 0.5, 0.2 becomes
/// 0.19922; [`rate`](Self::rate) reports the applied value). At exactly
/// `p = 0.5` one bit per unit suffices and eight units share a byte. The scale uses the
/// quantised rate, keeping the expectation exact.
#[derive(Debug, Clone, PartialEq)]
pub struct DropoutPlan {
    sites: Vec<Site>,
}

#[derive(Debug, Clone, PartialEq)]
struct Site {
    width: usize,
    /// Drop when the byte drawn is below this (0: never drop).
    threshold: u32,
    scale: f32,
    /// For p = 1/2: the 8 mask values of every byte, bit `b` of byte `v` at `8v + b`.
    bits: Vec<f32>,
}

/// Masks of `rows` rows for every site of a [`DropoutPlan`]; sites with rate 0
/// hold no values and mean "keep everything".
#[derive(Debug, Clone, Default)]
pub struct Masks {
    rows: usize,
    widths: Vec<usize>,
    sites: Vec<Vec<f32>>,
    draws: Vec<u8>,
}

impl DropoutPlan {
    /// A plan from `(width, rate)` pairs; rates in [0, 1).
    pub fn new(sites: &[(usize, f64)]) -> Result<Self> {
        let sites = sites
            .iter()
            .map(|&(width, p)| {
                check_rate("dropout rate", p)?;
                let threshold = ((p * 256.0).round() as u32).min(255);
                let scale = (256.0 / f64::from(256 - threshold)) as f32;
                let bits = if threshold == 128 {
                    (0..256usize)
                        .flat_map(|v| {
                            (0..8).map(move |b| if (v >> b) & 1 == 0 { 0.0 } else { scale })
                        })
                        .collect()
                } else {
                    Vec::new()
                };
                Ok(Site {
                    width,
                    threshold,
                    scale,
                    bits,
                })
            })
            .collect::<Result<_>>()?;
        Ok(DropoutPlan { sites })
    }

    /// Number of sites.
    pub fn len(&self) -> usize {
        self.sites.len()
    }

    /// Whether the plan has no site.
    pub fn is_empty(&self) -> bool {
        self.sites.is_empty()
    }

    /// Units per row at `site`.
    pub fn width(&self, site: usize) -> usize {
        self.sites[site].width
    }

    /// The rate actually applied at `site` (after quantisation).
    pub fn rate(&self, site: usize) -> f64 {
        f64::from(self.sites[site].threshold) / 256.0
    }

    /// Masks for `rows` rows, all drawn from `rng`, site by site, row by row.
    pub fn draw(&self, rows: usize, rng: &mut UailRng) -> Masks {
        let mut masks = Masks::default();
        self.draw_into(rows, rng, &mut masks);
        masks
    }

    /// [`draw`](Self::draw) into existing buffers (no allocation once warm).
    pub fn draw_into(&self, rows: usize, rng: &mut UailRng, masks: &mut Masks) {
        masks.rows = rows;
        masks.widths.clear();
        masks.sites.resize_with(self.sites.len(), Vec::new);
        for (site, values) in self.sites.iter().zip(masks.sites.iter_mut()) {
            masks.widths.push(site.width);
            values.clear();
            if site.threshold == 0 {
                continue;
            }
            let n = rows * site.width;
            values.resize(n, 0.0);
            let (threshold, scale) = (site.threshold, site.scale);
            if threshold == 128 {
                // p = 1/2: one bit per unit is an exact coin, 8 units per byte.
                masks.draws.resize(n.div_ceil(8), 0);
                rng.fill(masks.draws.as_mut_slice());
                let mut chunks = values.chunks_exact_mut(8);
                for (chunk, &byte) in (&mut chunks).zip(&masks.draws) {
                    chunk.copy_from_slice(&site.bits[usize::from(byte) * 8..][..8]);
                }
                let last = masks.draws.last().copied().unwrap_or(0);
                for (bit, v) in chunks.into_remainder().iter_mut().enumerate() {
                    *v = if (last >> bit) & 1 == 0 { 0.0 } else { scale };
                }
            } else {
                masks.draws.resize(n, 0);
                rng.fill(masks.draws.as_mut_slice());
                for (v, &d) in values.iter_mut().zip(&masks.draws) {
                    *v = if u32::from(d) < threshold { 0.0 } else { scale };
                }
            }
        }
    }

    /// Masks that keep everything (the deterministic pass).
    pub fn identity(&self, rows: usize) -> Masks {
        Masks {
            rows,
            widths: self.sites.iter().map(|s| s.width).collect(),
            sites: vec![Vec::new(); self.sites.len()],
            draws: Vec::new(),
        }
    }
}

/// Equal when rows, widths and every mask value agree (scratch buffers aside).
impl PartialEq for Masks {
    fn eq(&self, other: &Self) -> bool {
        self.rows == other.rows && self.widths == other.widths && self.sites == other.sites
    }
}

impl Masks {
    /// Rows per site.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of sites.
    pub fn len(&self) -> usize {
        self.sites.len()
    }

    /// Whether there is no site.
    pub fn is_empty(&self) -> bool {
        self.sites.is_empty()
    }

    /// Width of `site`.
    pub fn width(&self, site: usize) -> usize {
        self.widths[site]
    }

    /// All `rows × width` values of `site`, or `None` when it keeps everything.
    pub fn site(&self, site: usize) -> Option<&[f32]> {
        let v = &self.sites[site];
        (!v.is_empty()).then_some(v.as_slice())
    }

    /// Row `row` of `site`, or `None` when the site keeps everything.
    pub fn row(&self, site: usize, row: usize) -> Option<&[f32]> {
        let w = self.widths[site];
        self.site(site).map(|v| &v[row * w..(row + 1) * w])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::rng_from_seed;

    #[test]
    fn rate_and_scale_match_the_plan() {
        let plan = DropoutPlan::new(&[(1000, 0.2), (10, 0.0)]).unwrap();
        let masks = plan.draw(100, &mut rng_from_seed(3));
        let values = masks.site(0).unwrap();
        let dropped = values.iter().filter(|&&v| v == 0.0).count() as f64 / values.len() as f64;
        assert!((dropped - 0.2).abs() < 0.01, "{dropped}");
        // Inverted dropout: the mean mask is 1.
        let mean = values.iter().map(|&v| f64::from(v)).sum::<f64>() / values.len() as f64;
        assert!((mean - 1.0).abs() < 0.02, "{mean}");
        assert!(masks.site(1).is_none());
        assert_eq!(masks.row(0, 3).unwrap().len(), 1000);
        assert!(DropoutPlan::new(&[(3, 1.0)]).is_err());
        assert!(DropoutPlan::new(&[(3, f64::NAN)]).is_err());
    }

    #[test]
    fn same_seed_same_masks() {
        let plan = DropoutPlan::new(&[(64, 0.5), (32, 0.3)]).unwrap();
        assert_eq!(
            plan.draw(20, &mut rng_from_seed(9)),
            plan.draw(20, &mut rng_from_seed(9))
        );
        assert_ne!(
            plan.draw(20, &mut rng_from_seed(9)),
            plan.draw(20, &mut rng_from_seed(10))
        );
    }
}
