//! The 3D Siamese scorer: the PointNet embeds every candidate shape and the model shape in one
//! batch; a candidate's score is the cosine similarity of its embedding to the model's.

use std::time::Instant;

use super::timings::{SharedTimings, Stage, record};
use crate::error::{Error, Result};
use crate::geometry::PointCloud;
use crate::infer::{OnnxModel, Tensor};
use crate::tracker::CandidateScorer;

/// Shapes embedded per PointNet run. The network's activations grow with the batch (about
/// 1 MB a shape for 512 points): one run over 4,097 shapes once took 3.6 GiB. The paper's 16
/// candidates and the model fit in one chunk.
pub const POINTNET_CHUNK: usize = 64;

pub struct SiameseScorer {
    pointnet: OnnxModel,
    points: usize,
    timings: Option<SharedTimings>,
}

/// torch's `cosine_similarity` (each norm clamped at 1e-8), finite for zero vectors.
pub fn cosine_similarity(a: &[f32], b: &[f32]) -> f32 {
    let (mut dot, mut na, mut nb) = (0.0f64, 0.0f64, 0.0f64);
    for (&x, &y) in a.iter().zip(b) {
        let (x, y) = (x as f64, y as f64);
        dot += x * y;
        na += x * x;
        nb += y * y;
    }
    (dot / (na.sqrt().max(1e-8) * nb.sqrt().max(1e-8))) as f32
}

impl SiameseScorer {
    /// `points`: the shape size the network was trained with (the manifest's
    /// `siamese3d.points`).
    pub fn new(pointnet: OnnxModel, points: usize, timings: Option<SharedTimings>) -> Self {
        SiameseScorer {
            pointnet,
            points,
            timings,
        }
    }

    /// Appends one shape as `points` xyz rows. An empty shape becomes `points` zero points:
    /// exactly what the trainer's `resample` feeds the network for an empty crop, so its
    /// embedding (and score) is one the network has seen, and finite.
    fn push_shape(&self, shape: &PointCloud, out: &mut Vec<f32>) -> Result<()> {
        if shape.is_empty() {
            out.resize(out.len() + 3 * self.points, 0.0);
            return Ok(());
        }
        if shape.len() != self.points {
            return Err(Error::Tracker(format!(
                "the Siamese scorer takes shapes of {} points, got one of {}",
                self.points,
                shape.len()
            )));
        }
        out.extend(shape.points.iter().flat_map(|p| [p[0], p[1], p[2]]));
        Ok(())
    }
}

impl CandidateScorer for SiameseScorer {
    fn name(&self) -> &str {
        "siamese"
    }

    fn shape_points(&self) -> Option<usize> {
        Some(self.points)
    }

    fn score(&mut self, model: &PointCloud, candidates: &[PointCloud]) -> Result<Vec<f32>> {
        if candidates.is_empty() {
            return Ok(Vec::new());
        }
        let t = Instant::now();
        // The model shape last, as the trainer batches it; each chunk is one PointNet run.
        let shapes: Vec<&PointCloud> = candidates.iter().chain([model]).collect();
        // One flat buffer of every embedding, `dim` values each, filled chunk by chunk.
        let mut embeddings = Vec::new();
        let mut dim = 0;
        for chunk in shapes.chunks(POINTNET_CHUNK) {
            dim = self.embed(chunk, &mut embeddings)?;
        }
        if embeddings.len() != shapes.len() * dim {
            return Err(Error::Inference(format!(
                "{}: embeddings of different lengths across batches",
                self.pointnet.path().display()
            )));
        }
        record(&self.timings, Stage::PointNet, t);
        let t = Instant::now();
        let (rows, model_embedding) = embeddings.split_at(candidates.len() * dim);
        let scores = rows
            .chunks_exact(dim)
            .map(|c| cosine_similarity(c, model_embedding))
            .collect();
        record(&self.timings, Stage::Postprocess, t);
        Ok(scores)
    }
}

impl SiameseScorer {
    /// Appends one embedding per shape of `chunk` and returns the embedding's length.
    fn embed(&mut self, chunk: &[&PointCloud], out: &mut Vec<f32>) -> Result<usize> {
        let batch = chunk.len();
        let mut data = Vec::with_capacity(batch * self.points * 3);
        for shape in chunk {
            self.push_shape(shape, &mut data)?;
        }
        let input = Tensor::new(vec![batch as i64, self.points as i64, 3], data)?;
        let result = self.pointnet.run(&[input])?;
        let embedding = result.into_iter().next().ok_or_else(|| {
            Error::Inference(format!("{}: no output", self.pointnet.path().display()))
        })?;
        let dim = embedding.data.len() / batch;
        if dim == 0 || embedding.data.len() != batch * dim {
            return Err(Error::Inference(format!(
                "{}: {} values for {batch} embeddings",
                self.pointnet.path().display(),
                embedding.data.len()
            )));
        }
        out.extend_from_slice(&embedding.data);
        Ok(dim)
    }
}

#[cfg(test)]
mod tests {
    use super::cosine_similarity;

    #[test]
    fn cosine_similarity_is_torch_like_and_finite_on_zeros() {
        assert!((cosine_similarity(&[1.0, 0.0], &[2.0, 0.0]) - 1.0).abs() < 1e-6);
        assert!((cosine_similarity(&[1.0, 0.0], &[0.0, 3.0])).abs() < 1e-6);
        assert!((cosine_similarity(&[1.0, 1.0], &[-1.0, -1.0]) + 1.0).abs() < 1e-6);
        assert_eq!(cosine_similarity(&[0.0, 0.0], &[1.0, 2.0]), 0.0);
    }
}
