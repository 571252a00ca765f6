//! CSV files of records read by column name (recordings of live runs, experiment traces), with
//! errors that name the file and the record.

use anyhow::Context;
use serde::de::DeserializeOwned;
use std::path::Path;

/// Reads every record of the CSV file `path` (with a header row) as a `T`; `what` names the
/// file in errors ("the recording", "the trace"). An empty file is an error.
pub fn read<T: DeserializeOwned>(path: &Path, what: &str) -> anyhow::Result<Vec<T>> {
    let rows = read_possibly_empty(path, what)?;
    anyhow::ensure!(!rows.is_empty(), "{} holds no records", path.display());
    Ok(rows)
}

/// As [`read`], for a file where no record is a result (a record of rare events).
pub fn read_possibly_empty<T: DeserializeOwned>(path: &Path, what: &str) -> anyhow::Result<Vec<T>> {
    let mut reader = csv::Reader::from_path(path)
        .with_context(|| format!("opening {what} {}", path.display()))?;
    reader
        .deserialize::<T>()
        .enumerate()
        .map(|(i, row)| row.with_context(|| format!("{}: record {}", path.display(), i + 1)))
        .collect()
}
