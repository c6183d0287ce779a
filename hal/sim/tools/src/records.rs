//! A folder's records: one JSON line per scene, appended and synced as scenes finish,
//! so that a run killed at any point keeps every finished scene, and resumed from what
//! a kill left (collect and view-outcomes).

use crate::error::ToolError;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;

/// A folder that already holds a run must hold this one (the `keys` of its manifest
/// equal `want`'s), or resuming would mix two.
pub(crate) fn same_manifest(path: &Path, want: &Value, keys: &[&str]) -> Result<(), ToolError> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let m: Value = serde_json::from_str(&text).map_err(ToolError::at(path))?;
    match keys.iter().find(|&&k| m[k] != want[k]) {
        None => Ok(()),
        Some(k) => Err(ToolError::Input(format!(
            "{} holds a run with {k} {} (this run: {}): use another --out",
            path.display(),
            m[k],
            want[k]
        ))),
    }
}

/// A file's SHA-256 in hex: which weights a folder's records came from.
pub(crate) fn sha256_of(path: &Path) -> Result<String, ToolError> {
    use sha2::Digest;
    let bytes = std::fs::read(path).map_err(ToolError::at(path))?;
    Ok(sha2::Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect())
}

/// The records of an earlier run worth keeping, by index: complete lines (a kill may
/// have cut the last) that `problem` finds nothing wrong with, the first of each index.
/// If any were dropped the file is rewritten (whole) without them. Kept lines are
/// written back as they were read (a float's text does not round-trip through
/// serde_json's parser exactly). `tool` names the command in what it prints.
pub(crate) fn resume(
    path: &Path,
    tool: &str,
    problem: impl Fn(&Value) -> Option<String>,
) -> Result<BTreeMap<u64, Value>, ToolError> {
    let mut kept = BTreeMap::new();
    let text = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(kept),
        Err(e) => return Err(ToolError::at(path)(e)),
    };
    let complete = text.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    let mut dropped = (complete < text.len()) as usize;
    let mut lines = Vec::new();
    for line in text[..complete].split(|&b| b == b'\n').filter(|l| !l.is_empty()) {
        let checked = serde_json::from_slice::<Value>(line).map_err(|e| e.to_string()).and_then(|v| {
            let index = v["index"].as_u64().ok_or("no index")?;
            problem(&v).map_or(Ok((index, v)), Err)
        });
        match checked {
            Ok((index, v)) if !kept.contains_key(&index) => {
                kept.insert(index, v);
                lines.push(line);
            }
            Ok(_) => dropped += 1,
            Err(why) => {
                eprintln!("{tool}: a record of {} dropped (made again): {why}", path.display());
                dropped += 1;
            }
        }
    }
    if dropped > 0 {
        let mut out = Vec::new();
        for l in lines {
            out.extend_from_slice(l);
            out.push(b'\n');
        }
        imagemanip_weights::atomic::write(path, &out).map_err(ToolError::at(path))?;
    }
    if !kept.is_empty() {
        eprintln!("{tool}: resuming {}: {} scenes kept", path.display(), kept.len());
    }
    Ok(kept)
}

/// The scenes `todo`, each made by `one` on one of `jobs` threads (each with the state
/// `job_state` makes), their records appended to `path` as they finish (`on_record`
/// sees each), with a progress bar. A scene that fails is skipped with a warning; a
/// failed write or job state ends the run.
pub(crate) fn append_scenes<S>(
    path: &Path,
    todo: &[u64],
    jobs: usize,
    label: &'static str,
    job_state: impl Fn() -> Result<S, ToolError> + Sync,
    one: impl Fn(&mut S, u64) -> Result<Value, ToolError> + Sync,
    mut on_record: impl FnMut(&Value),
) -> Result<(), ToolError> {
    use std::sync::atomic::{AtomicBool, Ordering};
    enum Done {
        Scene(u64, Result<Value, ToolError>),
        NoJob(ToolError),
    }
    let mut file = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(ToolError::at(path))?;
    let (jobs, stop) = (jobs.max(1), AtomicBool::new(false));
    let (tx, rx) = std::sync::mpsc::channel();
    let bar = crate::progress::bar(todo.len() as u64, label);
    let failed = std::thread::scope(|s| {
        for j in 0..jobs {
            let (tx, stop, job_state, one) = (tx.clone(), &stop, &job_state, &one);
            s.spawn(move || {
                let mut state = match job_state() {
                    Ok(st) => st,
                    Err(e) => return drop(tx.send(Done::NoJob(e))),
                };
                for &i in todo.iter().skip(j).step_by(jobs) {
                    if stop.load(Ordering::Relaxed) || tx.send(Done::Scene(i, one(&mut state, i))).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for done in rx {
            match done {
                Done::Scene(_, Ok(v)) => {
                    bar.inc(1);
                    if let Err(e) = append(&mut file, &v) {
                        stop.store(true, Ordering::Relaxed);
                        return Some(ToolError::at(path)(e));
                    }
                    on_record(&v);
                }
                Done::Scene(i, Err(e)) => {
                    bar.inc(1);
                    bar.suspend(|| eprintln!("warning: scene {i} skipped: {e}"));
                }
                Done::NoJob(e) => {
                    stop.store(true, Ordering::Relaxed);
                    return Some(e);
                }
            }
        }
        None
    });
    bar.finish_and_clear();
    failed.map_or(Ok(()), Err)
}

/// One record, one line, on disk before the next.
fn append(f: &mut std::fs::File, v: &Value) -> std::io::Result<()> {
    use std::io::Write;
    let mut line = v.to_string();
    line.push('\n');
    f.write_all(line.as_bytes())?;
    f.flush()?;
    f.sync_data()
}
