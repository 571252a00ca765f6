//! Ensemble model directories: several networks of one recipe, trained from different
//! initialisation seeds on the same data, that the controller averages (`docs/results.md`,
//! "Robustness"). One network's closed loop depends on its seed; the mean of a few does much
//! less.
//!
//! An ensemble directory holds [`ENSEMBLE_FILE`] and one model directory per member:
//!
//! ```text
//! models/npv-c3/ensemble.json     {"format_version": 1, "members": ["member-1", "member-2", "member-3"]}
//! models/npv-c3/member-1/model.json, weights.safetensors
//! …
//! ```
//!
//! A directory with a `model.json` and no `ensemble.json` is an ensemble of one, so every
//! command that takes a model directory takes either.

use super::file::{Model, ModelError, META_FILE};
use serde::{Deserialize, Serialize};
use std::path::{Component, Path, PathBuf};

/// File name of the member list inside an ensemble directory.
pub const ENSEMBLE_FILE: &str = "ensemble.json";
/// The `format_version` of `ensemble.json` this code reads and writes.
pub const ENSEMBLE_FORMAT_VERSION: u32 = 1;

/// Contents of `ensemble.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnsembleManifest {
    /// [`ENSEMBLE_FORMAT_VERSION`].
    pub format_version: u32,
    /// The members' model directories, relative to the ensemble directory, in averaging order.
    pub members: Vec<String>,
}

/// The name of member `index` (0-based) in a directory written by `appj train --members`.
pub fn member_dir_name(index: usize) -> String {
    format!("member-{}", index + 1)
}

/// Whether `dir` is an ensemble directory (it holds [`ENSEMBLE_FILE`]).
pub fn is_ensemble(dir: &Path) -> bool {
    dir.join(ENSEMBLE_FILE).is_file()
}

/// The member directories of `dir`: those listed in its `ensemble.json`, or `dir` itself for a
/// single model. Checks the list (not empty, no duplicates, each a relative path inside `dir`)
/// but not the members' files.
pub fn member_dirs(dir: &Path) -> Result<Vec<PathBuf>, ModelError> {
    let path = dir.join(ENSEMBLE_FILE);
    if !path.is_file() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let p = path.display().to_string();
    let text = std::fs::read_to_string(&path).map_err(|error| ModelError::Io {
        path: p.clone(),
        error,
    })?;
    let manifest: EnsembleManifest =
        serde_json::from_str(&text).map_err(|error| ModelError::Meta {
            path: p.clone(),
            error,
        })?;
    if manifest.format_version != ENSEMBLE_FORMAT_VERSION {
        return Err(ModelError::Ensemble(format!(
            "{p}: format version {} is not supported (expected {ENSEMBLE_FORMAT_VERSION})",
            manifest.format_version
        )));
    }
    if manifest.members.is_empty() {
        return Err(ModelError::Ensemble(format!("{p} lists no members")));
    }
    let mut dirs = Vec::with_capacity(manifest.members.len());
    for name in &manifest.members {
        let rel = Path::new(name);
        let inside = rel
            .components()
            .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
            && rel.components().next().is_some();
        if !inside {
            return Err(ModelError::Ensemble(format!(
                "{p}: member {name:?} is not a relative path inside the ensemble directory"
            )));
        }
        let d = dir.join(rel);
        if dirs.contains(&d) {
            return Err(ModelError::Ensemble(format!(
                "{p}: member {name:?} is listed twice"
            )));
        }
        dirs.push(d);
    }
    Ok(dirs)
}

/// Loads every member of the model or ensemble directory `dir` and checks that they can be
/// averaged: one architecture and one set of scalers (trained on the same series).
pub fn load_members(dir: &Path) -> Result<Vec<Model>, ModelError> {
    let dirs = member_dirs(dir)?;
    if dirs.len() == 1 && dirs[0] == dir && !dir.join(META_FILE).is_file() {
        // Say what a model directory should hold rather than only "model.json: not found".
        return Err(ModelError::Ensemble(format!(
            "no model at {}: neither {} (a model) nor {} (an ensemble) exists",
            dir.display(),
            dir.join(META_FILE).display(),
            dir.join(ENSEMBLE_FILE).display()
        )));
    }
    let models = dirs
        .iter()
        .map(|d| Model::load(d))
        .collect::<Result<Vec<_>, _>>()?;
    let first = &models[0].meta;
    for (d, m) in dirs.iter().zip(&models).skip(1) {
        if m.meta.architecture != first.architecture {
            return Err(ModelError::Ensemble(format!(
                "member {} has the architecture {}, member {} has {}",
                d.display(),
                m.meta.architecture,
                dirs[0].display(),
                first.architecture
            )));
        }
        if m.meta.scalers != first.scalers {
            return Err(ModelError::Ensemble(format!(
                "member {} was trained with other scalers than member {} (other data)",
                d.display(),
                dirs[0].display()
            )));
        }
    }
    Ok(models)
}

/// Writes `ensemble.json` into `dir` listing `members` (relative directory names).
pub fn save_manifest(dir: &Path, members: &[String]) -> Result<(), ModelError> {
    let manifest = EnsembleManifest {
        format_version: ENSEMBLE_FORMAT_VERSION,
        members: members.to_vec(),
    };
    let path = dir.join(ENSEMBLE_FILE);
    let io = |error| ModelError::Io {
        path: path.display().to_string(),
        error,
    };
    std::fs::create_dir_all(dir).map_err(io)?;
    let text = serde_json::to_string_pretty(&manifest).expect("a manifest serialises");
    std::fs::write(&path, text + "\n").map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped(rel: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
    }

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("appj-ensemble-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn copy_model(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for f in [META_FILE, super::super::WEIGHTS_FILE] {
            std::fs::copy(from.join(f), to.join(f)).unwrap();
        }
    }

    #[test]
    fn a_model_directory_is_an_ensemble_of_one() {
        let dir = shipped("models/neural-dnn");
        assert!(!is_ensemble(&dir));
        assert_eq!(member_dirs(&dir).unwrap(), vec![dir.clone()]);
        assert_eq!(load_members(&dir).unwrap().len(), 1);
    }

    #[test]
    fn an_ensemble_loads_its_members_in_order() {
        let d = scratch("order");
        let single = shipped("models/neural-dnn");
        copy_model(&single, &d.join("b"));
        copy_model(&single, &d.join("a"));
        save_manifest(&d, &["b".into(), "a".into()]).unwrap();
        assert!(is_ensemble(&d));
        assert_eq!(member_dirs(&d).unwrap(), vec![d.join("b"), d.join("a")]);
        let models = load_members(&d).unwrap();
        assert_eq!(models.len(), 2);
        assert_eq!(models[0], Model::load(&single).unwrap());
        let e = Model::load(&d).unwrap_err().to_string();
        assert!(
            e.contains("is an ensemble") && e.contains(ENSEMBLE_FILE),
            "{e}"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_bad_manifest_is_a_clear_error() {
        let d = scratch("bad");
        copy_model(&shipped("models/neural-dnn"), &d.join("m"));
        let cases: [(&str, &str); 6] = [
            (
                r#"{"format_version": 1, "members": []}"#,
                "lists no members",
            ),
            (
                r#"{"format_version": 2, "members": ["m"]}"#,
                "format version 2",
            ),
            (
                r#"{"format_version": 1, "members": ["../m"]}"#,
                "not a relative path",
            ),
            (
                r#"{"format_version": 1, "members": ["/tmp"]}"#,
                "not a relative path",
            ),
            (
                r#"{"format_version": 1, "members": ["m", "m"]}"#,
                "listed twice",
            ),
            (r#"{"format_version": 1, "members": "m"}"#, "invalid"),
        ];
        for (text, expected) in cases {
            std::fs::write(d.join(ENSEMBLE_FILE), text).unwrap();
            let e = load_members(&d).unwrap_err().to_string();
            assert!(e.contains(expected), "{text}: {e}");
        }
        std::fs::write(
            d.join(ENSEMBLE_FILE),
            r#"{"format_version": 1, "members": ["m", "missing"]}"#,
        )
        .unwrap();
        let e = load_members(&d).unwrap_err().to_string();
        assert!(e.contains("missing") && e.contains(META_FILE), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn members_of_other_shapes_or_data_are_refused() {
        let d = scratch("mixed");
        copy_model(&shipped("models/neural-dnn"), &d.join("dnn"));
        copy_model(&shipped("models/npv-c3/member-1"), &d.join("hyper"));
        save_manifest(&d, &["dnn".into(), "hyper".into()]).unwrap();
        let e = load_members(&d).unwrap_err().to_string();
        assert!(e.contains("architecture"), "{e}");

        // The same network with other scalers: as if trained on another series.
        let meta = d.join("dnn2").join(META_FILE);
        copy_model(&shipped("models/neural-dnn"), &d.join("dnn2"));
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&meta).unwrap()).unwrap();
        v["scalers"]["ts_c"]["max"] = serde_json::json!(80.0);
        std::fs::write(&meta, v.to_string()).unwrap();
        save_manifest(&d, &["dnn".into(), "dnn2".into()]).unwrap();
        let e = load_members(&d).unwrap_err().to_string();
        assert!(e.contains("scalers"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_directory_without_a_model_says_what_it_lacks() {
        let d = scratch("empty");
        let e = load_members(&d).unwrap_err().to_string();
        assert!(e.contains(META_FILE) && e.contains(ENSEMBLE_FILE), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }
}
