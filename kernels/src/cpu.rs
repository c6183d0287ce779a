//! The CPU at hand: its model and its data caches, as Linux read them from CPUID
//! (`/proc/cpuinfo`, `/sys/devices/system/cpu/cpu0/cache`). The conv blocking sizes its
//! L1-resident weight chunks from the L1d size; the benchmarks print all of it beside
//! their tables. Where the OS does not say (another OS, a stripped container), a size is
//! `None` and the blocking falls back to a 32 KiB L1d, the smallest of current x86 cores.

use std::path::Path;
use std::sync::OnceLock;

/// What the kernels and benchmarks know of the CPU they run on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CpuInfo {
    /// The model name (`/proc/cpuinfo`), with its family and model numbers where given.
    pub model: String,
    /// Per-core L1 data cache, bytes.
    pub l1d: Option<usize>,
    /// Per-core (or per-cluster) L2, bytes.
    pub l2: Option<usize>,
    /// Last-level cache, bytes.
    pub l3: Option<usize>,
}

/// L1d assumed when the OS does not report one.
pub const FALLBACK_L1D: usize = 32 * 1024;

impl CpuInfo {
    /// Read once per process (the first call reads files and allocates: call it at load,
    /// not on a hot path; `PackedConv::pack` does).
    pub fn get() -> &'static CpuInfo {
        static INFO: OnceLock<CpuInfo> = OnceLock::new();
        INFO.get_or_init(|| CpuInfo::read(Path::new("/proc/cpuinfo"), Path::new("/sys/devices/system/cpu/cpu0/cache")))
    }

    /// From a cpuinfo file and a sysfs cache folder (tests pass their own).
    pub fn read(cpuinfo: &Path, cache_dir: &Path) -> CpuInfo {
        let text = std::fs::read_to_string(cpuinfo).unwrap_or_default();
        let field = |key: &str| {
            text.lines()
                .find(|l| l.split(':').next().is_some_and(|k| k.trim() == key))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        };
        let mut model = field("model name").unwrap_or_else(|| std::env::consts::ARCH.to_string());
        if let (Some(fam), Some(m)) = (field("cpu family"), field("model")) {
            model = format!("{model} (family {fam}, model {m})");
        }
        let (mut l1d, mut l2, mut l3) = (None, None, None);
        for i in 0..8 {
            let dir = cache_dir.join(format!("index{i}"));
            let read = |f: &str| std::fs::read_to_string(dir.join(f)).ok().map(|s| s.trim().to_string());
            let (Some(level), Some(kind), Some(size)) = (read("level"), read("type"), read("size")) else {
                continue;
            };
            let Some(bytes) = parse_size(&size) else { continue };
            match (level.as_str(), kind.as_str()) {
                ("1", "Data") => l1d = Some(bytes),
                ("2", "Unified" | "Data") => l2 = Some(bytes),
                ("3", "Unified") => l3 = Some(bytes),
                _ => {}
            }
        }
        CpuInfo { model, l1d, l2, l3 }
    }

    /// The L1d size the blocking plans with.
    pub fn l1d_or_fallback(&self) -> usize {
        self.l1d.unwrap_or(FALLBACK_L1D)
    }
}

impl std::fmt::Display for CpuInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let kib = |s: Option<usize>| s.map_or("unknown".to_string(), |b| format!("{} KiB", b / 1024));
        write!(
            f,
            "{}; L1d {}, L2 {}, L3 {} (per core, L3 shared)",
            self.model,
            kib(self.l1d),
            kib(self.l2),
            kib(self.l3)
        )
    }
}

/// sysfs sizes: `32K`, `1024K`, `16M`, or plain bytes.
pub fn parse_size(s: &str) -> Option<usize> {
    let s = s.trim();
    let (num, mul) = match s.chars().last()? {
        'K' | 'k' => (&s[..s.len() - 1], 1024),
        'M' | 'm' => (&s[..s.len() - 1], 1024 * 1024),
        'G' | 'g' => (&s[..s.len() - 1], 1024 * 1024 * 1024),
        _ => (s, 1),
    };
    num.parse::<usize>().ok().and_then(|n| n.checked_mul(mul)).filter(|&b| b > 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_as_sysfs_writes_them() {
        assert_eq!(parse_size("32K"), Some(32 * 1024));
        assert_eq!(parse_size("32768K\n"), Some(32 * 1024 * 1024));
        assert_eq!(parse_size("2M"), Some(2 * 1024 * 1024));
        assert_eq!(parse_size("4096"), Some(4096));
        assert_eq!(parse_size("0K"), None);
        assert_eq!(parse_size("K"), None);
        assert_eq!(parse_size("lots"), None);
        assert_eq!(parse_size("99999999999999999999G"), None);
    }

    #[test]
    fn a_fake_cpu_reads_back_whole() {
        let dir = std::env::temp_dir().join(format!("imagemanip-cpu-{}", std::process::id()));
        let cache = dir.join("cache");
        for (i, level, kind, size) in [
            (0, "1", "Data", "48K"),
            (1, "1", "Instruction", "32K"),
            (2, "2", "Unified", "2048K"),
            (3, "3", "Unified", "105M"),
        ] {
            let d = cache.join(format!("index{i}"));
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join("level"), format!("{level}\n")).unwrap();
            std::fs::write(d.join("type"), format!("{kind}\n")).unwrap();
            std::fs::write(d.join("size"), format!("{size}\n")).unwrap();
        }
        let cpuinfo = dir.join("cpuinfo");
        std::fs::write(&cpuinfo, "processor\t: 0\ncpu family\t: 6\nmodel\t\t: 143\nmodel name\t: Intel Xeon\n")
            .unwrap();
        let info = CpuInfo::read(&cpuinfo, &cache);
        assert_eq!(info.model, "Intel Xeon (family 6, model 143)");
        assert_eq!((info.l1d, info.l2, info.l3), (Some(48 * 1024), Some(2 << 20), Some(105 << 20)));
        assert_eq!(info.l1d_or_fallback(), 48 * 1024);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_cpu_the_os_does_not_describe_falls_back() {
        let none = Path::new("/nonexistent/imagemanip");
        let info = CpuInfo::read(none, none);
        assert_eq!((info.l1d, info.l2, info.l3), (None, None, None));
        assert_eq!(info.l1d_or_fallback(), FALLBACK_L1D);
        assert!(!info.model.is_empty());
    }
}
