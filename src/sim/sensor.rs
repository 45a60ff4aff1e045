//! The Velodyne HDL-64E as mounted on the KITTI car (docs/simulator.md#sensor-model): beam table,
//! firing pattern, ray drop, range noise and the reflectance model.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::geom::{Aabb, Material, V3};

/// Per-laser elevation of KITTI's unit in storage order, top → bottom, degrees
/// (docs/simulator.md#beam-table).
pub const KITTI_ELEVATIONS_DEG: [f64; 64] = [
    2.65, 2.29, 2.03, 1.59, 1.32, 0.82, 0.55, 0.13, -0.21, -0.60, -0.93, -1.29, -1.74, -2.06,
    -2.39, -2.75, -3.06, -3.49, -3.77, -4.12, -4.41, -4.72, -5.03, -5.34, -5.68, -5.98, -6.27,
    -6.54, -6.89, -7.23, -7.45, -7.82, -8.43, -8.95, -9.41, -9.79, -10.27, -10.74, -11.24, -11.68,
    -12.12, -12.55, -13.08, -13.60, -14.18, -14.61, -15.11, -15.47, -16.08, -16.61, -17.16, -17.62,
    -18.12, -18.53, -18.98, -19.53, -20.05, -20.65, -21.13, -21.54, -21.99, -22.63, -23.15, -23.63,
];

pub const N_LASERS: usize = 64;

/// How consecutive firings step in azimuth.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AzimuthPattern {
    /// 360° / n_firings (the spec's default).
    Uniform,
    /// KITTI's measured bimodal steps: six of 0.179° then one of 0.086°.
    Bimodal,
}

/// Sensor settings shared by all sequences.
#[derive(Debug, Clone)]
pub struct SensorConfig {
    pub firings_per_laser: usize,
    pub azimuth_pattern: AzimuthPattern,
    pub sweep_seconds: f64,
    pub rolling_shutter: bool,
    /// KITTI mode clips at 80 m; spec mode at 120 m.
    pub max_range: f64,
    pub min_range: f64,
    pub height: f64,
    pub range_noise_sigma: f64,
    pub laser_bias_sigma: f64,
    pub elevation_jitter_deg: f64,
    /// Random drop probability is drawn per sequence from this range.
    pub random_drop: (f64, f64),
    /// false writes every reflectance as 0 (ablation switch, docs/simulator.md#sensor-model).
    pub intensity: bool,
    pub ego_self_occlusion: bool,
    /// Domain randomisation, drawn per sequence (off by default).
    pub randomisation: Randomisation,
}

/// Domain-randomisation knobs (docs/simulator.md#domain-randomisation). Each sequence draws its
/// values once from its own seed, so a randomised data set is as reproducible as a plain one;
/// [`Randomisation::off`] keeps every value at the sensor's defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct Randomisation {
    /// Probability that a laser is dead for the whole sequence (beam dropout).
    pub beam_dropout: f64,
    /// σ of a per-laser log-gain on the reflectance, fixed per sequence.
    pub intensity_gain_sigma: f64,
    /// Range of a factor on the per-ray range noise and the per-laser range bias.
    pub range_noise_scale: (f64, f64),
    /// Half-range (m) of a uniform offset of the sensor's mounting height.
    pub height_jitter: f64,
    /// σ (degrees) of an extra mounting pitch.
    pub pitch_jitter_deg: f64,
    /// Range of a factor on the firings per laser (horizontal point density).
    pub density_scale: (f64, f64),
}

impl Randomisation {
    /// Every knob fixed: the sensor exactly as configured.
    pub fn off() -> Randomisation {
        Randomisation {
            beam_dropout: 0.0,
            intensity_gain_sigma: 0.0,
            range_noise_scale: (1.0, 1.0),
            height_jitter: 0.0,
            pitch_jitter_deg: 0.0,
            density_scale: (1.0, 1.0),
        }
    }

    /// The documented training ranges: 2 % dead lasers, ±15 % per-laser gain, range noise
    /// ×0.5–2, ±10 cm height, 0.5° pitch, 0.7–1.15× density.
    pub fn training() -> Randomisation {
        Randomisation {
            beam_dropout: 0.02,
            intensity_gain_sigma: 0.15,
            range_noise_scale: (0.5, 2.0),
            height_jitter: 0.10,
            pitch_jitter_deg: 0.5,
            density_scale: (0.7, 1.15),
        }
    }

    pub fn is_off(&self) -> bool {
        *self == Randomisation::off()
    }
}

impl Default for Randomisation {
    fn default() -> Self {
        Randomisation::off()
    }
}

/// A uniform draw from `(lo, hi)`, or `lo` when the range is empty.
fn draw(range: (f64, f64), rng: &mut ChaCha8Rng) -> f64 {
    if range.1 > range.0 {
        rng.random_range(range.0..range.1)
    } else {
        range.0
    }
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            firings_per_laser: 2150,
            azimuth_pattern: AzimuthPattern::Uniform,
            sweep_seconds: 0.1,
            rolling_shutter: true,
            max_range: 80.0,
            min_range: 1.45,
            height: 1.73,
            range_noise_sigma: 0.02,
            laser_bias_sigma: 0.015,
            elevation_jitter_deg: 0.05,
            random_drop: (0.02, 0.05),
            intensity: true,
            ego_self_occlusion: true,
            randomisation: Randomisation::off(),
        }
    }
}

/// The ego car's body in the sensor frame (a Passat-like wagon under a roof-rack sensor,
/// docs/simulator.md#mounting-and-ego-body). Only its shadow matters: rays into it return nothing.
pub fn ego_body_boxes(height: f64) -> Vec<Aabb> {
    let ground = -height;
    vec![
        // Lower body (bonnet, doors, boot), up to the belt line.
        Aabb {
            min: [-2.45, -0.9, ground + 0.2],
            max: [2.05, 0.9, ground + 0.88],
        },
        // Cabin and roof; the sensor sits 0.3 m above the roof, over its front third.
        Aabb {
            min: [-0.85, -0.55, ground + 0.88],
            max: [0.35, 0.55, -0.30],
        },
        // The wagon's roof falls towards the tailgate.
        Aabb {
            min: [-1.6, -0.55, ground + 0.88],
            max: [-0.85, 0.55, -0.55],
        },
        // Boot lid: higher than the bonnet.
        Aabb {
            min: [-2.45, -0.85, ground + 0.88],
            max: [-1.6, 0.85, ground + 0.9],
        },
    ]
}

/// One physical unit: the table plus per-sequence calibration residuals.
#[derive(Debug, Clone)]
pub struct SensorUnit {
    pub config: SensorConfig,
    /// Elevations in radians, storage order.
    pub elevation: [f64; N_LASERS],
    pub cos_el: [f64; N_LASERS],
    pub sin_el: [f64; N_LASERS],
    pub range_bias: [f64; N_LASERS],
    pub random_drop: f64,
    /// Per-ray range noise σ (the configured one, scaled when randomised).
    pub range_noise_sigma: f64,
    /// Lasers switched off for the sequence (beam dropout).
    pub dead: [bool; N_LASERS],
    /// Per-laser reflectance gain (1 unless randomised).
    pub gain: [f64; N_LASERS],
    /// Extra mounting pitch (radians), added to the ego's.
    pub pitch_offset: f64,
    /// Azimuth (radians, counter-clockwise from +x) and time offset of every firing.
    pub azimuth: Vec<f64>,
    pub cos_az: Vec<f64>,
    pub sin_az: Vec<f64>,
    pub fire_time: Vec<f64>,
    /// Firings blocked by the ego body, `laser * n + firing`.
    pub ego_mask: Vec<bool>,
}

impl SensorUnit {
    pub fn new(config: &SensorConfig, rng: &mut ChaCha8Rng) -> SensorUnit {
        let jitter = centered_normal(config.elevation_jitter_deg);
        let mut elevation = [0.0; N_LASERS];
        let mut unit_bias = [0.0; N_LASERS];
        let standard = rand_distr::StandardNormal;
        for i in 0..N_LASERS {
            elevation[i] = (KITTI_ELEVATIONS_DEG[i] + jitter.sample(rng)).to_radians();
            unit_bias[i] = standard.sample(rng);
        }
        let (lo, hi) = config.random_drop;
        let random_drop = if hi > lo {
            rng.random_range(lo..hi)
        } else {
            lo
        };
        // Domain randomisation draws from its own stream, so switching it on changes nothing
        // else about the sequence.
        let mut dr = ChaCha8Rng::seed_from_u64(rng.random::<u64>() ^ 0xd0_5eed);
        let r = &config.randomisation;
        let mut config = config.clone();
        let (mut dead, mut gain) = ([false; N_LASERS], [1.0; N_LASERS]);
        let mut pitch_offset = 0.0;
        let mut noise_scale = 1.0;
        if !r.is_off() {
            noise_scale = draw(r.range_noise_scale, &mut dr);
            let g = centered_normal(r.intensity_gain_sigma);
            for i in 0..N_LASERS {
                dead[i] = r.beam_dropout > 0.0 && dr.random_bool(r.beam_dropout.min(1.0));
                gain[i] = g.sample(&mut dr).exp();
            }
            config.height += draw((-r.height_jitter, r.height_jitter), &mut dr);
            pitch_offset = centered_normal(r.pitch_jitter_deg)
                .sample(&mut dr)
                .to_radians();
            let density = draw(r.density_scale, &mut dr);
            config.firings_per_laser =
                ((config.firings_per_laser as f64 * density).round() as usize).max(16);
        }
        let range_bias = unit_bias.map(|z| z * config.laser_bias_sigma.max(0.0) * noise_scale);
        let range_noise_sigma = config.range_noise_sigma * noise_scale;
        let config = &config;
        let n = config.firings_per_laser.max(1);
        let azimuth: Vec<f64> = match config.azimuth_pattern {
            AzimuthPattern::Uniform => (0..n)
                .map(|k| k as f64 * std::f64::consts::TAU / n as f64)
                .collect(),
            AzimuthPattern::Bimodal => {
                let mut a = 0.0f64;
                (0..n)
                    .map(|k| {
                        let v = a;
                        a += if k % 7 == 6 { 0.086 } else { 0.179 };
                        v.to_radians() % std::f64::consts::TAU
                    })
                    .collect()
            }
        };
        let fire_time = azimuth
            .iter()
            .map(|a| {
                if config.rolling_shutter {
                    a / std::f64::consts::TAU * config.sweep_seconds
                } else {
                    0.0
                }
            })
            .collect();
        let mut unit = SensorUnit {
            config: config.clone(),
            cos_el: elevation.map(f64::cos),
            sin_el: elevation.map(f64::sin),
            elevation,
            range_bias,
            random_drop,
            range_noise_sigma,
            dead,
            gain,
            pitch_offset,
            cos_az: azimuth.iter().map(|a| a.cos()).collect(),
            sin_az: azimuth.iter().map(|a| a.sin()).collect(),
            azimuth,
            fire_time,
            ego_mask: Vec::new(),
        };
        unit.ego_mask = unit.compute_ego_mask();
        unit
    }

    pub fn n_firings(&self) -> usize {
        self.azimuth.len()
    }

    /// Unit direction of a firing in the sensor frame.
    #[inline]
    pub fn direction(&self, laser: usize, firing: usize) -> V3 {
        let ce = self.cos_el[laser];
        [
            ce * self.cos_az[firing],
            ce * self.sin_az[firing],
            self.sin_el[laser],
        ]
    }

    fn compute_ego_mask(&self) -> Vec<bool> {
        let n = self.n_firings();
        let mut mask = vec![false; N_LASERS * n];
        if !self.config.ego_self_occlusion {
            return mask;
        }
        let body = ego_body_boxes(self.config.height);
        for laser in 0..N_LASERS {
            for k in 0..n {
                let d = self.direction(laser, k);
                let inv = [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]];
                mask[laser * n + k] = body.iter().any(|b| b.hit([0.0; 3], inv, 10.0).is_some());
            }
        }
        mask
    }

    /// Whether a hit on `mat` at range `r` with incidence `cos_inc` comes back; consumes random
    /// numbers from the laser's stream.
    pub fn keeps_return(&self, mat: &Material, r: f64, cos_inc: f64, rng: &mut ChaCha8Rng) -> bool {
        let u: f64 = rng.random();
        if (mat.keep as f64) < 1.0 && u >= mat.keep as f64 {
            return false;
        }
        // Blensor's datasheet rule (a return beyond 50 m needs ρ ≥ 0.10 + 0.01·(d − 50)),
        // softened by a logistic of width 5 m.
        let rho_eff = if mat.retro {
            mat.rho as f64
        } else {
            mat.rho as f64 * cos_inc.max(0.0).sqrt()
        };
        let d_max = 50.0 + 100.0 * (rho_eff - 0.10);
        let p_keep = 1.0 / (1.0 + ((r - d_max) / 5.0).exp());
        let v: f64 = rng.random();
        v < p_keep
    }

    /// Reflectance in [0, 0.99], quantised to 0.01 (docs/simulator.md#reflectance).
    pub fn reflectance(
        &self,
        mat: &Material,
        r: f64,
        cos_inc: f64,
        gain: f64,
        rng: &mut ChaCha8Rng,
    ) -> f32 {
        let noise: f64 = sample_std_normal(rng) * 0.03;
        let zero: f64 = rng.random();
        if !self.config.intensity || zero < zero_probability(r) {
            return 0.0;
        }
        // KITTI's reflectance is nearly flat in incidence (road at grazing angles still reads
        // 0.23–0.35 within 20 m, docs/simulator.md#reflectance), so only a mild cosine term is
        // kept.
        let incidence = if mat.retro {
            1.0
        } else {
            0.8 + 0.2 * cos_inc.clamp(0.0, 1.0)
        };
        let v = mat.rho as f64 * incidence * range_falloff(r) * gain + noise;
        let q = (v.clamp(0.0, 0.99) * 100.0).round() / 100.0;
        q as f32
    }
}

/// N(0, σ), with a non-finite or negative σ treated as 0 (a degenerate, always-valid normal).
pub fn centered_normal(sigma: f64) -> Normal<f64> {
    let s = if sigma.is_finite() && sigma > 0.0 {
        sigma
    } else {
        0.0
    };
    match Normal::new(0.0, s) {
        Ok(n) => n,
        Err(_) => unreachable!("a finite, non-negative standard deviation is valid"),
    }
}

#[inline]
pub fn sample_std_normal(rng: &mut ChaCha8Rng) -> f64 {
    rand_distr::StandardNormal.sample(rng)
}

/// g(d) of docs/simulator.md#reflectance: 1 below 20 m, ≈0.5 at 40 m, ≈0.1 at 65 m.
pub fn range_falloff(r: f64) -> f64 {
    if r <= 20.0 {
        1.0
    } else {
        (-0.0082 * (r - 20.0).powf(1.48)).exp()
    }
}

/// Explicit zero-reflectance probability by range (docs/simulator.md#reflectance), lowered where
/// the noise floor already produces zeros: the measured fractions are the sum of both.
pub fn zero_probability(r: f64) -> f64 {
    const KNOTS: [(f64, f64); 7] = [
        (0.0, 0.07),
        (10.0, 0.05),
        (20.0, 0.06),
        (30.0, 0.12),
        (45.0, 0.35),
        (52.0, 0.72),
        (80.0, 0.86),
    ];
    if r >= KNOTS[KNOTS.len() - 1].0 {
        return KNOTS[KNOTS.len() - 1].1;
    }
    for w in KNOTS.windows(2) {
        let ((r0, p0), (r1, p1)) = (w[0], w[1]);
        if r < r1 {
            return p0 + (p1 - p0) * (r - r0) / (r1 - r0);
        }
    }
    KNOTS[KNOTS.len() - 1].1
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn table_has_kitti_block_spacing() {
        let upper: f64 = (KITTI_ELEVATIONS_DEG[0] - KITTI_ELEVATIONS_DEG[31]) / 31.0;
        let lower: f64 = (KITTI_ELEVATIONS_DEG[32] - KITTI_ELEVATIONS_DEG[63]) / 31.0;
        assert!((upper - 0.338).abs() < 0.01, "{upper}");
        assert!((lower - 0.490).abs() < 0.01, "{lower}");
    }

    #[test]
    fn firings_start_ahead_and_turn_counter_clockwise() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let unit = SensorUnit::new(&SensorConfig::default(), &mut rng);
        assert_eq!(unit.n_firings(), 2150);
        let d0 = unit.direction(10, 0);
        let d1 = unit.direction(10, 100);
        assert!(d0[0] > 0.99 && d0[1].abs() < 1e-9);
        assert!(d1[1] > 0.0, "second firing turns towards +y");
        assert!(unit.fire_time[2149] < 0.1 && unit.fire_time[1075] > 0.049);
    }

    #[test]
    fn ego_body_shadows_rear_of_lowest_lasers_only() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let unit = SensorUnit::new(&SensorConfig::default(), &mut rng);
        let n = unit.n_firings();
        let rear = n / 2;
        assert!(unit.ego_mask[63 * n + rear]);
        assert!(!unit.ego_mask[10 * n + rear]);
        assert!(
            !unit.ego_mask[63 * n + n / 4],
            "side of the lowest laser stays open"
        );
    }
}
