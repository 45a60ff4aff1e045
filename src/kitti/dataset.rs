use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use super::{Calib, ClassFilter, LabelRow, ObjectClass, layout, read_label_file, read_velodyne};
use crate::error::{Error, Result};
use crate::geometry::{Box3, PointCloud};

/// One annotated frame of a tracklet.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackletFrame {
    pub frame: u32,
    /// Ground truth in the velodyne frame.
    pub bbox: Box3,
    pub occluded: i32,
    pub truncated: f64,
}

/// One object track of one scene, as Open3DSOT extracts it: rows of one `(scene, track_id)` with
/// an exactly matching class, sorted by frame, evaluated from first to last annotated frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Tracklet {
    pub scene: u32,
    pub track_id: i64,
    pub class: ObjectClass,
    pub frames: Vec<TrackletFrame>,
}

/// A KITTI tracking data set on disk (real or simulated).
#[derive(Debug, Clone)]
pub struct Dataset {
    root: PathBuf,
    scenes: Vec<u32>,
    apply_rect: bool,
}

impl Dataset {
    /// Opens `root` (the folder holding `training/`). `apply_rect = false` drops `R_rect` as the
    /// published trackers do (docs/protocol.md#rectification-and-leaderboard-parity), for leaderboard parity.
    pub fn open(root: &Path, apply_rect: bool) -> Result<Dataset> {
        if !root.is_dir() {
            return Err(Error::invalid_file(
                root,
                "data set directory does not exist",
            ));
        }
        let label_dir = layout::label_dir(root);
        let entries = std::fs::read_dir(&label_dir).map_err(|e| Error::io(&label_dir, e))?;
        let mut scenes = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|e| Error::io(&label_dir, e))?;
            let name = entry.file_name();
            let name = name.to_string_lossy();
            if let Some(stem) = name.strip_suffix(".txt")
                && stem.len() == 4
                && let Ok(scene) = stem.parse::<u32>()
            {
                scenes.push(scene);
            }
        }
        scenes.sort_unstable();
        if scenes.is_empty() {
            return Err(Error::invalid_file(
                &label_dir,
                "no label files (SSSS.txt) found",
            ));
        }
        Ok(Dataset {
            root: root.to_path_buf(),
            scenes,
            apply_rect,
        })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Scenes that have a label file.
    pub fn scenes(&self) -> &[u32] {
        &self.scenes
    }

    pub fn apply_rect(&self) -> bool {
        self.apply_rect
    }

    pub fn calib(&self, scene: u32) -> Result<Calib> {
        Calib::read(&layout::calib_path(&self.root, scene))
    }

    pub fn labels(&self, scene: u32) -> Result<Vec<LabelRow>> {
        read_label_file(&layout::label_path(&self.root, scene))
    }

    /// Tracklets of `scenes` whose class passes `class`. Scenes absent from the data set are
    /// skipped with a warning, so a split list can name scenes a partial copy lacks.
    pub fn tracklets(&self, scenes: &[u32], class: ClassFilter) -> Result<Vec<Tracklet>> {
        let mut out = Vec::new();
        for &scene in scenes {
            if !self.scenes.contains(&scene) {
                tracing::warn!(scene, root = %self.root.display(), "scene of the split has no label file; skipped");
                continue;
            }
            let rows = self.labels(scene)?;
            if !rows.iter().any(|r| class.accepts(r.class)) {
                continue;
            }
            let calib = self.calib(scene)?;
            let mut groups: BTreeMap<i64, Tracklet> = BTreeMap::new();
            for row in rows.iter().filter(|r| class.accepts(r.class)) {
                let t = groups.entry(row.track_id).or_insert_with(|| Tracklet {
                    scene,
                    track_id: row.track_id,
                    class: row.class,
                    frames: Vec::new(),
                });
                if t.class != row.class {
                    return Err(Error::invalid_file(
                        &layout::label_path(&self.root, scene),
                        format!(
                            "track {} changes class from {} to {} at frame {}",
                            row.track_id, t.class, row.class, row.frame
                        ),
                    ));
                }
                t.frames.push(TrackletFrame {
                    frame: row.frame,
                    bbox: calib.label_to_box(row, self.apply_rect),
                    occluded: row.occluded,
                    truncated: row.truncated,
                });
            }
            for (_, mut t) in groups {
                t.frames.sort_by_key(|f| f.frame);
                out.push(t);
            }
        }
        Ok(out)
    }

    /// The points of one frame. A missing file (KITTI lacks 0001/000177–000180) becomes a single
    /// dummy point at the origin, as the published loaders do; any other problem is an error.
    pub fn load_points(&self, scene: u32, frame: u32) -> Result<PointCloud> {
        let path = layout::velodyne_path(&self.root, scene, frame);
        if !path.exists() {
            tracing::warn!(path = %path.display(), "velodyne frame missing; using one dummy point");
            return Ok(PointCloud::new(vec![[0.0; 4]]));
        }
        read_velodyne(&path)
    }

    /// A SHA-256 over the label and calib files of `scenes` and the names and sizes of their
    /// velodyne files: identifies the data an evaluation ran on without reading every scan.
    pub fn fingerprint(&self, scenes: &[u32]) -> Result<String> {
        let mut h = Sha256::new();
        for &scene in scenes.iter().filter(|s| self.scenes.contains(s)) {
            for path in [
                layout::label_path(&self.root, scene),
                layout::calib_path(&self.root, scene),
            ] {
                let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
                h.update(scene.to_le_bytes());
                h.update(&bytes);
            }
            let dir = layout::velodyne_path(&self.root, scene, 0)
                .parent()
                .map(Path::to_path_buf)
                .unwrap_or_default();
            if let Ok(entries) = std::fs::read_dir(&dir) {
                let mut files: Vec<(String, u64)> = entries
                    .filter_map(|e| e.ok())
                    .map(|e| {
                        let len = e.metadata().map(|m| m.len()).unwrap_or(0);
                        (e.file_name().to_string_lossy().into_owned(), len)
                    })
                    .collect();
                files.sort();
                for (name, len) in files {
                    h.update(name.as_bytes());
                    h.update(len.to_le_bytes());
                }
            }
        }
        Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
    }
}
