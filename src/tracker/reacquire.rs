//! The widened search of a LOST track: where the target may be now, and the candidates that
//! cover it. Two ways are measured (docs/lost.md): the generator run over a grid of tiles around
//! the predicted box (for the RPN: the learned search over several BEV windows), and a coarse
//! scan of boxes over the same area, kept by how many points they hold and scored directly.

use serde::{Deserialize, Serialize};

use super::{LostConfig, ProposalContext, ProposalGenerator, Proposals, SearchRegion};
use crate::error::Result;
use crate::geometry::{Box3, PointCloud};

/// What the tracker does while a track is LOST.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, clap::ValueEnum, Serialize, Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum ReacquireMode {
    /// Search as usual around the last box (the model is still frozen while LOST).
    #[default]
    Off,
    /// The generator over a grid of tiles around the predicted box, plus the usual search.
    Tiles,
    /// A coarse grid of boxes over the tiles' area, plus the usual search.
    Scan,
}

/// The tile centres: `last` (the usual search) first, then a `tiles_per_axis`² grid of
/// `spacing` around `predicted`, in its frame and with its yaw.
pub fn tile_references(
    last: &Box3,
    predicted: &Box3,
    tiles_per_axis: usize,
    spacing: f64,
) -> Vec<Box3> {
    let half = (tiles_per_axis / 2) as i64;
    let mut tiles = vec![*last];
    for i in -half..=half {
        for j in -half..=half {
            tiles.push(predicted.offset(i as f64 * spacing, j as f64 * spacing, 0.0, 0.0));
        }
    }
    tiles
}

/// The candidates of a widened search (`mode` is `Tiles` or `Scan`).
pub struct Widened<'a> {
    pub mode: ReacquireMode,
    pub config: &'a LostConfig,
    pub last: &'a Box3,
    pub predicted: &'a Box3,
    pub frame: &'a PointCloud,
    pub model: &'a PointCloud,
    pub count: usize,
    pub crop_scale: f64,
}

impl Widened<'_> {
    /// How far apart the tiles are: twice what one search of `generator` reaches.
    fn spacing(&self, generator: &dyn ProposalGenerator) -> f64 {
        generator
            .reach_m()
            .filter(|r| r.is_finite() && *r > 0.0)
            .map_or(self.config.tile_spacing_m, |r| 2.0 * r)
    }

    /// The usual proposals around `last` and the widened ones; the generator's scores kept
    /// when it has them (scan boxes then score 0).
    pub fn propose(&self, generator: &mut dyn ProposalGenerator) -> Result<Proposals> {
        let spacing = self.spacing(generator);
        let tiles = tile_references(
            self.last,
            self.predicted,
            self.config.tiles_per_axis,
            spacing,
        );
        match self.mode {
            ReacquireMode::Scan => {
                let usual = self.run(generator, self.last)?;
                let half = 0.5 * self.config.tiles_per_axis as f64 * spacing;
                let scan = self.scan(half);
                let scored = usual.scores().is_some();
                let (mut boxes, scores) = usual.into_parts();
                let mut scores = scores.unwrap_or_default();
                scores.resize(boxes.len(), 0.0);
                scores.extend(std::iter::repeat_n(0.0, scan.len()));
                boxes.extend(scan);
                Ok(if scored {
                    Proposals::scored(boxes.into_iter().zip(scores))
                } else {
                    Proposals::unscored(boxes)
                })
            }
            _ => {
                let mut all = Vec::new();
                for tile in &tiles {
                    all.push(self.run(generator, tile)?);
                }
                Ok(self.keep_best(all))
            }
        }
    }

    fn run(&self, generator: &mut dyn ProposalGenerator, reference: &Box3) -> Result<Proposals> {
        generator.propose(&ProposalContext {
            reference,
            frame: self.frame,
            model: self.model,
            count: self.count,
        })
    }

    /// Every tile's candidates, cut to `reacquire_candidates`: the best by the generator's
    /// score, or evenly spaced ones when it gives none.
    fn keep_best(&self, tiles: Vec<Proposals>) -> Proposals {
        let keep = self.config.reacquire_candidates;
        let scored = tiles.iter().all(|p| p.scores().is_some());
        let mut pairs: Vec<(Box3, f32)> = Vec::new();
        for tile in tiles {
            let (boxes, scores) = tile.into_parts();
            let scores = scores.unwrap_or_else(|| vec![0.0; boxes.len()]);
            pairs.extend(boxes.into_iter().zip(scores));
        }
        if scored {
            // Stable: equal scores keep tile order, the usual search first.
            pairs.sort_by(|a, b| b.1.total_cmp(&a.1));
            pairs.truncate(keep);
            Proposals::scored(pairs)
        } else {
            let step = pairs.len().div_ceil(keep).max(1);
            Proposals::unscored(pairs.into_iter().step_by(step).map(|(b, _)| b).collect())
        }
    }

    /// Boxes of the predicted box's size and yaw every `scan_spacing_m` over ±`half` m around
    /// it, those whose crop holds at least `scan_min_points` points, at most
    /// `scan_max_candidates` of them (the fullest first, grid order on ties).
    fn scan(&self, half: f64) -> Vec<Box3> {
        let c = self.config;
        let steps = (half / c.scan_spacing_m).floor() as i64;
        let mut grid = Vec::new();
        for i in -steps..=steps {
            for j in -steps..=steps {
                grid.push(self.predicted.offset(
                    i as f64 * c.scan_spacing_m,
                    j as f64 * c.scan_spacing_m,
                    0.0,
                    0.0,
                ));
            }
        }
        let region = SearchRegion::new(self.frame, &grid, self.crop_scale);
        let mut full: Vec<(usize, Box3)> = grid
            .into_iter()
            .map(|b| (region.crop_canonical(&b, self.crop_scale).len(), b))
            .filter(|(n, _)| *n >= c.scan_min_points)
            .collect();
        full.sort_by_key(|f| std::cmp::Reverse(f.0));
        full.truncate(c.scan_max_candidates);
        full.into_iter().map(|(_, b)| b).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_cover_a_grid_around_the_prediction_after_the_last_box() {
        let last = Box3::new([1.0, 1.0, 0.0], [4.0, 2.0, 1.5], 0.0);
        let predicted = Box3::new(
            [10.0, 0.0, 0.0],
            [4.0, 2.0, 1.5],
            std::f64::consts::FRAC_PI_2,
        );
        let tiles = tile_references(&last, &predicted, 3, 5.0);
        assert_eq!(tiles.len(), 10);
        assert_eq!(tiles[0], last);
        assert_eq!(tiles[5], predicted, "the centre tile");
        // In the predicted box's frame: its +x is the world's +y.
        assert!((tiles[8].y - 5.0).abs() < 1e-9 && (tiles[8].x - 10.0).abs() < 1e-9);
        assert!(tiles.iter().all(|t| t.l == 4.0 && t.w == 2.0));
    }
}
