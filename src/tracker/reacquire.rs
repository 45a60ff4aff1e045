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

    /// The usual proposals around `last` first, then the widened ones; returns them and how
    /// many are the usual ones. The generator's scores are kept when it has them (scan boxes
    /// then score 0).
    pub fn propose(&self, generator: &mut dyn ProposalGenerator) -> Result<(Proposals, usize)> {
        let spacing = self.spacing(generator);
        let usual = self.run(generator, self.last)?;
        let n_usual = usual.boxes().len();
        let wide = match self.mode {
            ReacquireMode::Scan => {
                let half = 0.5 * self.config.tiles_per_axis as f64 * spacing;
                let boxes = self.scan(half);
                let zeros = vec![0.0; boxes.len()];
                Proposals::scored(boxes.into_iter().zip(zeros))
            }
            _ => {
                let tiles = tile_references(
                    self.last,
                    self.predicted,
                    self.config.tiles_per_axis,
                    spacing,
                );
                let mut all = Vec::new();
                for tile in &tiles[1..] {
                    all.push(self.run(generator, tile)?);
                }
                self.keep_best(all)
            }
        };
        let scored = usual.scores().is_some();
        let (mut boxes, scores) = usual.into_parts();
        let mut scores = scores.unwrap_or_else(|| vec![0.0; boxes.len()]);
        let (wide_boxes, wide_scores) = wide.into_parts();
        scores.extend(wide_scores.unwrap_or_else(|| vec![0.0; wide_boxes.len()]));
        boxes.extend(wide_boxes);
        let proposals = if scored {
            Proposals::scored(boxes.into_iter().zip(scores))
        } else {
            Proposals::unscored(boxes)
        };
        Ok((proposals, n_usual))
    }

    fn run(&self, generator: &mut dyn ProposalGenerator, reference: &Box3) -> Result<Proposals> {
        generator.propose(&ProposalContext {
            reference,
            frame: self.frame,
            model: self.model,
            count: self.count,
        })
    }

    /// The widened tiles' candidates, cut to `reacquire_candidates`: the best by the
    /// generator's score, or evenly spaced ones when it gives none.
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
            // Stable: equal scores keep tile order.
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
        full.sort_by_key(|(n, _)| std::cmp::Reverse(*n));
        full.truncate(c.scan_max_candidates);
        full.into_iter().map(|(_, b)| b).collect()
    }
}

/// The candidate a LOST step moves to, given the usual search's `usual` first candidates and the
/// widened ones after them: the usual choice `usual_best`, unless a widened candidate's score,
/// less `reacquire_distance_weight` per metre from the predicted box, beats the usual choice's
/// by `switch_margin` (a car elsewhere looks like the target to the scorer; the usual box is
/// often right even while LOST).
pub fn widened_choice(
    scores: &[f32],
    candidates: &[Box3],
    usual: usize,
    usual_best: usize,
    predicted: &Box3,
    config: &LostConfig,
) -> usize {
    let adjusted = |i: usize| {
        let d = ((candidates[i].x - predicted.x).powi(2) + (candidates[i].y - predicted.y).powi(2))
            .sqrt();
        f64::from(scores[i]) - config.reacquire_distance_weight * d
    };
    let wide = (usual..scores.len()).max_by(|&a, &b| adjusted(a).total_cmp(&adjusted(b)));
    match wide {
        Some(w) if adjusted(w) > f64::from(scores[usual_best]) + config.switch_margin => w,
        _ => usual_best,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_widened_candidate_must_beat_the_usual_one_by_the_margin() {
        let mut config = crate::config::Config::load(None).expect("config").lost;
        config.switch_margin = 0.1;
        config.reacquire_distance_weight = 0.01;
        let at = |x: f64| Box3::new([x, 0.0, 0.0], [4.0, 2.0, 1.5], 0.0);
        let candidates = [at(0.0), at(1.0), at(5.0), at(20.0)];
        let predicted = at(5.0);
        // Usual: 0 and 1 (best 0, 0.5). Widened: 5 m (0.55 at the prediction) and 20 m (0.9,
        // less 0.15 for 15 m).
        let pick =
            |scores: [f32; 4]| widened_choice(&scores, &candidates, 2, 0, &predicted, &config);
        assert_eq!(pick([0.5, 0.4, 0.55, 0.3]), 0, "within the margin: stay");
        assert_eq!(pick([0.5, 0.4, 0.65, 0.3]), 2, "beats it by more than 0.1");
        assert_eq!(
            pick([0.5, 0.4, 0.3, 0.9]),
            3,
            "0.75 after the distance: still better"
        );
        assert_eq!(pick([0.5, 0.4, 0.3, 0.7]), 0, "0.55 after the distance");
    }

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
