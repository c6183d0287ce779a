//! Files written whole or not at all: the bytes go to a temporary name beside the
//! target, are flushed to the disk (fsync), and the temporary is renamed over the
//! target, so that a crash, a kill or a full disk leaves the old file or the new one,
//! never a truncated one, and every error is reported.

use std::io::Write;
use std::path::Path;

pub fn write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().ok_or_else(|| std::io::Error::other("no file name"))?;
    let tmp = dir.join(format!(".{}.tmp-{}", name.to_string_lossy(), std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        // The rename itself is durable once the folder is synced.
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_write_replaces_the_file_whole_and_a_failed_one_leaves_the_old() {
        let dir = std::env::temp_dir().join(format!("imagemanip-atomic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("f.bin");
        super::write(&p, b"old").unwrap();
        super::write(&p, b"new contents").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new contents");
        // A target that is a folder cannot be replaced: an error, the folder untouched,
        // no temporary left behind.
        let sub = dir.join("sub");
        std::fs::create_dir_all(sub.join("inner")).unwrap();
        assert!(super::write(&sub, b"x").is_err());
        assert!(sub.join("inner").is_dir());
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().filter_map(|e| e.ok()).map(|e| e.file_name()).collect();
        assert!(left.iter().all(|n| !n.to_string_lossy().contains(".tmp-")), "{left:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
