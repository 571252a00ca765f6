//! The model directory: `weights.safetensors` (f32 tensors, `[out, in]` row-major) and
//! `model.json` (architecture, scalers, provenance, metrics and the controller's precomputed
//! `θ_o^LS` and `M`). Layout: `docs/model-format.md`.

use super::{Architecture, Dense, Network, Weights};
use crate::data::{Scalers, Split, TimeSeriesMeta};
use nalgebra::{DMatrix, DVector};
use safetensors::{tensor::TensorView, Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The version of the model format written by this code.
pub const FORMAT_VERSION: u32 = 1;
/// File name of the weights inside a model directory.
pub const WEIGHTS_FILE: &str = "weights.safetensors";
/// File name of the metadata inside a model directory.
pub const META_FILE: &str = "model.json";

/// Why a model directory could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A file is missing or unreadable, or could not be written.
    #[error("model file {path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error (in the message, so not also a `source()` that would print it
        /// twice in an error chain).
        error: std::io::Error,
    },
    /// `model.json` is not valid JSON of the expected structure.
    #[error("model metadata {path} is invalid: {error}")]
    Meta {
        /// The file.
        path: String,
        /// The underlying error (in the message).
        error: serde_json::Error,
    },
    /// The format version is not one this code reads.
    #[error("model format version {found} is not supported (expected {FORMAT_VERSION})")]
    UnsupportedVersion {
        /// The version in the file.
        found: u32,
    },
    /// The architecture in `model.json` is not valid.
    #[error("invalid architecture: {0}")]
    Architecture(String),
    /// `weights.safetensors` is corrupt (bad header, truncated data, …).
    #[error("weights file {path} is corrupt: {reason}")]
    Corrupt {
        /// The file.
        path: String,
        /// What the safetensors reader reported.
        reason: String,
    },
    /// A tensor the architecture needs is absent.
    #[error("tensor {0} is missing from the weights file")]
    MissingTensor(String),
    /// A tensor the architecture does not have is present.
    #[error("tensor {0} is not part of the architecture")]
    UnexpectedTensor(String),
    /// A tensor or matrix has the wrong shape.
    #[error("{name} has shape {found:?}, expected {expected:?}")]
    Shape {
        /// Tensor or field name.
        name: String,
        /// Shape required by the architecture.
        expected: Vec<usize>,
        /// Shape found.
        found: Vec<usize>,
    },
    /// A tensor is not stored as f32.
    #[error("tensor {name} has dtype {found}, expected F32")]
    Dtype {
        /// Tensor name.
        name: String,
        /// Dtype found.
        found: String,
    },
    /// A tensor or matrix contains NaN or infinity.
    #[error("{0} contains non-finite values")]
    NonFinite(String),
    /// An ensemble directory's member list is invalid, or its members cannot be averaged.
    #[error("ensemble: {0}")]
    Ensemble(String),
}

/// Where the training data came from: enough to regenerate it when it was simulated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DataProvenance {
    /// The time series' own metadata (for `appj gen-data` data it holds the generator settings
    /// including the seed).
    pub timeseries: TimeSeriesMeta,
    /// Number of samples of the time series.
    pub samples: usize,
    /// The chronological split used.
    pub split: Split,
}

/// Contents of `model.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// The network's shape (and horizons).
    pub architecture: Architecture,
    /// Min-max scalers fitted on the training part; the network works in scaled units.
    pub scalers: Scalers,
    /// Provenance of the training data.
    pub data: DataProvenance,
    /// Training settings and statistics (free-form, written by `appj train`).
    pub training: serde_json::Value,
    /// Metrics at the end of training (free-form, see `appj evaluate`).
    pub metrics: serde_json::Value,
    /// `θ_o^LS = [W_o^LS b_o^LS]`, `n_y N` rows of `n_l + 1` (row-major), scaled units.
    pub theta_ls: Vec<Vec<f64>>,
    /// `M = col(Φ_HL, 1ᵀ) Y_f^†` on the training Hankel, `n_l + 1` rows of `n_y N`.
    pub m: Vec<Vec<f64>>,
}

/// A trained model: metadata and weights, validated against each other.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    /// Contents of `model.json`.
    pub meta: ModelMeta,
    /// The network weights (from f32 storage).
    pub weights: Weights,
}

fn rows_to_matrix(
    name: &str,
    rows: &[Vec<f64>],
    shape: (usize, usize),
) -> Result<DMatrix<f64>, ModelError> {
    let found = vec![rows.len(), rows.first().map_or(0, Vec::len)];
    if rows.len() != shape.0 || rows.iter().any(|r| r.len() != shape.1) {
        return Err(ModelError::Shape {
            name: name.into(),
            expected: vec![shape.0, shape.1],
            found,
        });
    }
    let m = DMatrix::from_fn(shape.0, shape.1, |r, c| rows[r][c]);
    if m.iter().any(|x| !x.is_finite()) {
        return Err(ModelError::NonFinite(name.into()));
    }
    Ok(m)
}

/// A matrix as a list of rows (the JSON layout of `θ_o^LS` and `M`).
pub fn matrix_to_rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    m.row_iter().map(|r| r.iter().copied().collect()).collect()
}

impl Model {
    /// `θ_o^LS`, `n_y N × (n_lifted + 1)`, scaled units.
    pub fn theta_ls(&self) -> DMatrix<f64> {
        let a = &self.meta.architecture;
        rows_to_matrix(
            "theta_ls",
            &self.meta.theta_ls,
            (a.dims().output_dim(), a.n_lifted() + 1),
        )
        .expect("validated on load")
    }

    /// `M = col(Φ, 1ᵀ) Y_f^†` (`Φ` the lifted vectors), `(n_lifted + 1) × n_y N`, scaled
    /// units.
    pub fn m(&self) -> DMatrix<f64> {
        let a = &self.meta.architecture;
        rows_to_matrix("m", &self.meta.m, (a.n_lifted() + 1, a.dims().output_dim()))
            .expect("validated on load")
    }

    /// The network with the least-squares output layer `θ_o^LS` (what the controller uses).
    pub fn network(&self) -> Network {
        Network::new(
            &self.meta.architecture,
            self.weights.clone(),
            self.theta_ls(),
            self.meta.scalers,
        )
    }

    /// Checks shapes and finiteness of everything in the metadata and the weights.
    pub fn validate(&self) -> Result<(), ModelError> {
        let a = &self.meta.architecture;
        if self.meta.format_version != FORMAT_VERSION {
            return Err(ModelError::UnsupportedVersion {
                found: self.meta.format_version,
            });
        }
        a.validate().map_err(ModelError::Architecture)?;
        rows_to_matrix(
            "theta_ls",
            &self.meta.theta_ls,
            (a.dims().output_dim(), a.n_lifted() + 1),
        )?;
        rows_to_matrix("m", &self.meta.m, (a.n_lifted() + 1, a.dims().output_dim()))?;
        let shapes = a.tensor_shapes();
        let layers: Vec<&Dense> = self.weights.layers().collect();
        if layers.len() * 2 != shapes.len() {
            return Err(ModelError::Architecture(format!(
                "{} layers of weights for {} tensors",
                layers.len(),
                shapes.len()
            )));
        }
        for (l, pair) in layers.iter().zip(shapes.chunks(2)) {
            let (wn, ws) = &pair[0];
            let (bn, bs) = &pair[1];
            let found = vec![l.w.nrows(), l.w.ncols()];
            if &found != ws {
                return Err(ModelError::Shape {
                    name: wn.clone(),
                    expected: ws.clone(),
                    found,
                });
            }
            if &vec![l.b.len()] != bs {
                return Err(ModelError::Shape {
                    name: bn.clone(),
                    expected: bs.clone(),
                    found: vec![l.b.len()],
                });
            }
        }
        Ok(())
    }

    /// Writes `model.json` and `weights.safetensors` into `dir` (created if needed).
    pub fn save(&self, dir: &Path) -> Result<(), ModelError> {
        self.validate()?;
        let io = |path: &Path| {
            let p = path.display().to_string();
            move |error| ModelError::Io { path: p, error }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let meta_path = dir.join(META_FILE);
        let text = serde_json::to_string_pretty(&self.meta).map_err(|error| ModelError::Meta {
            path: meta_path.display().to_string(),
            error,
        })?;
        std::fs::write(&meta_path, text + "\n").map_err(io(&meta_path))?;

        let shapes = self.meta.architecture.tensor_shapes();
        let mut buffers: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (l, pair) in self.weights.layers().zip(shapes.chunks(2)) {
            // Row-major [out, in]: transpose of nalgebra's column-major storage.
            let w: Vec<u8> =
                l.w.transpose()
                    .iter()
                    .flat_map(|&x| (x as f32).to_le_bytes())
                    .collect();
            let b: Vec<u8> = l.b.iter().flat_map(|&x| (x as f32).to_le_bytes()).collect();
            buffers.push((pair[0].0.clone(), pair[0].1.clone(), w));
            buffers.push((pair[1].0.clone(), pair[1].1.clone(), b));
        }
        let views = buffers
            .iter()
            .map(|(n, s, d)| TensorView::new(Dtype::F32, s.clone(), d).map(|v| (n.clone(), v)))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| ModelError::Corrupt {
                path: WEIGHTS_FILE.into(),
                reason: e.to_string(),
            })?;
        let wpath = dir.join(WEIGHTS_FILE);
        let bytes = safetensors::serialize(views, None).map_err(|e| ModelError::Corrupt {
            path: wpath.display().to_string(),
            reason: e.to_string(),
        })?;
        std::fs::write(&wpath, bytes).map_err(io(&wpath))
    }

    /// Reads and validates a model directory.
    pub fn load(dir: &Path) -> Result<Self, ModelError> {
        let meta_path = dir.join(META_FILE);
        let mp = meta_path.display().to_string();
        let text = std::fs::read_to_string(&meta_path).map_err(|error| {
            if error.kind() == std::io::ErrorKind::NotFound && super::ensemble::is_ensemble(dir) {
                ModelError::Ensemble(format!(
                    "{} is an ensemble of models, not one model: pass one of its members \
                     (listed in its {})",
                    dir.display(),
                    super::ensemble::ENSEMBLE_FILE
                ))
            } else {
                ModelError::Io {
                    path: mp.clone(),
                    error,
                }
            }
        })?;
        let meta: ModelMeta =
            serde_json::from_str(&text).map_err(|error| ModelError::Meta { path: mp, error })?;
        if meta.format_version != FORMAT_VERSION {
            return Err(ModelError::UnsupportedVersion {
                found: meta.format_version,
            });
        }
        meta.architecture
            .validate()
            .map_err(ModelError::Architecture)?;
        let wpath = dir.join(WEIGHTS_FILE);
        let wp = wpath.display().to_string();
        let bytes = std::fs::read(&wpath).map_err(|error| ModelError::Io {
            path: wp.clone(),
            error,
        })?;
        let st = SafeTensors::deserialize(&bytes).map_err(|e| ModelError::Corrupt {
            path: wp,
            reason: e.to_string(),
        })?;
        let shapes = meta.architecture.tensor_shapes();
        for name in st.names() {
            if !shapes.iter().any(|(n, _)| n == name) {
                return Err(ModelError::UnexpectedTensor(name.to_string()));
            }
        }
        let read = |name: &str, shape: &[usize]| -> Result<Vec<f64>, ModelError> {
            let t = st
                .tensor(name)
                .map_err(|_| ModelError::MissingTensor(name.to_string()))?;
            if t.dtype() != Dtype::F32 {
                return Err(ModelError::Dtype {
                    name: name.into(),
                    found: format!("{:?}", t.dtype()),
                });
            }
            if t.shape() != shape {
                return Err(ModelError::Shape {
                    name: name.into(),
                    expected: shape.to_vec(),
                    found: t.shape().to_vec(),
                });
            }
            let v: Vec<f64> = t
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                .collect();
            if v.iter().any(|x| !x.is_finite()) {
                return Err(ModelError::NonFinite(name.into()));
            }
            Ok(v)
        };
        let mut layers = Vec::new();
        for pair in shapes.chunks(2) {
            let (wn, ws) = &pair[0];
            let (bn, bs) = &pair[1];
            let w = read(wn, ws)?;
            let b = read(bn, bs)?;
            layers.push(Dense {
                w: DMatrix::from_row_slice(ws[0], ws[1], &w),
                b: DVector::from_vec(b),
            });
        }
        let n_fixed = meta.architecture.n_fixed();
        let output = layers.pop().expect("at least the output layer");
        let hyper = layers.split_off(n_fixed);
        let model = Model {
            meta,
            weights: Weights {
                fixed: layers,
                hyper,
                output,
            },
        };
        model.validate()?;
        Ok(model)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{Horizons, SignalScaler};
    use crate::nn::Preset;
    use rand::SeedableRng;

    fn model() -> Model {
        let arch = Preset::C1.architecture(Horizons::default(), true);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let weights = Weights::init(&arch, &mut rng);
        let s = |min, max| SignalScaler { min, max };
        let theta = weights.trained_theta();
        let m = DMatrix::from_fn(arch.n_lifted() + 1, 20, |r, c| (r * 20 + c) as f64 * 0.01);
        Model {
            meta: ModelMeta {
                format_version: FORMAT_VERSION,
                architecture: arch,
                scalers: Scalers {
                    power_w: s(1.5, 8.0),
                    flow_slm: s(1.0, 6.0),
                    ts_c: s(25.0, 60.0),
                    tg_c: Some(s(30.0, 200.0)),
                    d_mm: s(2.0, 7.0),
                },
                data: DataProvenance {
                    timeseries: TimeSeriesMeta {
                        sample_time_s: 0.5,
                        source: "test".into(),
                        generator: serde_json::Value::Null,
                        outputs: Default::default(),
                    },
                    samples: 0,
                    split: Split::default(),
                },
                training: serde_json::Value::Null,
                metrics: serde_json::Value::Null,
                theta_ls: matrix_to_rows(&theta),
                m: matrix_to_rows(&m),
            },
            weights,
        }
    }

    fn tmp(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("appj-model-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn edit_meta(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
        let p = dir.join(META_FILE);
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        f(&mut v);
        std::fs::write(&p, v.to_string()).unwrap();
    }

    #[test]
    fn save_load_round_trip_is_exact_at_f32() {
        let dir = tmp("roundtrip");
        let m = model();
        m.save(&dir).unwrap();
        let back = Model::load(&dir).unwrap();
        // Weights were drawn in f64 and are stored as f32.
        for (a, b) in m.weights.layers().zip(back.weights.layers()) {
            assert!((&a.w - &b.w).abs().max() < 1e-6);
            assert!((&a.b - &b.b).abs().max() < 1e-6);
        }
        // θ and M go through JSON text (serde_json parses to within an ulp).
        assert!((back.theta_ls() - m.theta_ls()).abs().max() < 1e-15);
        assert!((back.m() - m.m()).abs().max() < 1e-14);
        assert_eq!(back.m().shape(), (33, 20));
        // A second save/load gives the same weights bit for bit.
        back.save(&dir).unwrap();
        assert_eq!(Model::load(&dir).unwrap().weights, back.weights);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn every_broken_file_gives_its_error() {
        let dir = tmp("broken");
        let m = model();
        let missing = Model::load(&dir).unwrap_err();
        assert!(matches!(missing, ModelError::Io { .. }));
        // The cause is in the message once, also where a chain of sources is printed.
        let chain = format!("{:#}", anyhow::Error::from(missing));
        assert_eq!(chain.matches("os error").count(), 1, "{chain}");

        m.save(&dir).unwrap();
        std::fs::write(dir.join(META_FILE), "{ not json").unwrap();
        assert!(matches!(Model::load(&dir), Err(ModelError::Meta { .. })));

        m.save(&dir).unwrap();
        edit_meta(&dir, |v| v["format_version"] = 99.into());
        assert!(matches!(
            Model::load(&dir),
            Err(ModelError::UnsupportedVersion { found: 99 })
        ));

        m.save(&dir).unwrap();
        edit_meta(&dir, |v| {
            v["architecture"]["main_hidden"] = serde_json::json!([])
        });
        assert!(matches!(
            Model::load(&dir),
            Err(ModelError::Architecture(_))
        ));

        m.save(&dir).unwrap();
        edit_meta(&dir, |v| {
            v["theta_ls"]
                .as_array_mut()
                .unwrap()
                .pop()
                .map(|_| ())
                .unwrap()
        });
        assert!(
            matches!(Model::load(&dir), Err(ModelError::Shape { name, .. }) if name == "theta_ls")
        );

        // Weights of another architecture: shape mismatch on the first tensor.
        m.save(&dir).unwrap();
        edit_meta(&dir, |v| {
            v["architecture"]["main_hidden"] = serde_json::json!([16])
        });
        assert!(matches!(Model::load(&dir), Err(ModelError::Shape { .. })));

        // A plain-DNN header over HyperDNN weights: hyper tensors are unexpected.
        m.save(&dir).unwrap();
        edit_meta(&dir, |v| {
            v["architecture"]["hyper_hidden"] = serde_json::Value::Null
        });
        assert!(matches!(
            Model::load(&dir),
            Err(ModelError::UnexpectedTensor(_))
        ));

        // A deeper hypernetwork header: its extra tensors are missing.
        m.save(&dir).unwrap();
        edit_meta(&dir, |v| {
            v["architecture"]["hyper_hidden"] = serde_json::json!([16, 16])
        });
        assert!(matches!(
            Model::load(&dir),
            Err(ModelError::MissingTensor(_)) | Err(ModelError::Shape { .. })
        ));

        // Right names and shapes, stored as F64: a dtype error.
        m.save(&dir).unwrap();
        let wp = dir.join(WEIGHTS_FILE);
        let as_f64: Vec<(String, Vec<usize>, Vec<u8>)> = m
            .meta
            .architecture
            .tensor_shapes()
            .into_iter()
            .map(|(n, s)| {
                let len: usize = s.iter().product();
                (n, s, vec![0u8; len * 8])
            })
            .collect();
        let views: Vec<_> = as_f64
            .iter()
            .map(|(n, s, d)| {
                (
                    n.clone(),
                    TensorView::new(Dtype::F64, s.clone(), d).unwrap(),
                )
            })
            .collect();
        std::fs::write(&wp, safetensors::serialize(views, None).unwrap()).unwrap();
        assert!(matches!(Model::load(&dir), Err(ModelError::Dtype { .. })));

        m.save(&dir).unwrap();
        let bytes = std::fs::read(&wp).unwrap();
        std::fs::write(&wp, &bytes[..bytes.len() / 2]).unwrap();
        assert!(matches!(Model::load(&dir), Err(ModelError::Corrupt { .. })));
        std::fs::write(&wp, b"garbage").unwrap();
        assert!(matches!(Model::load(&dir), Err(ModelError::Corrupt { .. })));

        let mut nan = m.clone();
        nan.weights.output.w[(0, 0)] = f64::NAN;
        nan.save(&dir).unwrap();
        assert!(
            matches!(Model::load(&dir), Err(ModelError::NonFinite(name)) if name == "output.weight")
        );

        m.save(&dir).unwrap();
        std::fs::remove_file(&wp).unwrap();
        assert!(matches!(Model::load(&dir), Err(ModelError::Io { .. })));
        std::fs::remove_dir_all(dir).unwrap();
    }
}
