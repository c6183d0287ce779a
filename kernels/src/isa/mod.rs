//! ISA paths, chosen once per process (or per plan), never per element.
//!
//! A path is one file: a [`Simd16`](crate::simd::Simd16) implementation plus one
//! `entry_points!` line that instantiates every kernel family inside that ISA's
//! `#[target_feature]` context; and one line in [`REGISTRY`] below.

mod avx2;
mod avx512;
mod portable;

use crate::KernelError;
use std::sync::OnceLock;

pub(crate) type ConvRowFn = unsafe fn(&crate::conv::kernel::ConvRowArgs, usize);
pub(crate) type WinoFn = unsafe fn(&crate::conv::winograd::WinoArgs, usize);
pub(crate) type TaskFn<A> = unsafe fn(&A, usize);

/// Which direct micro-kernel a conv call runs.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ConvKey {
    /// Channel blocks and pixels per tile.
    pub nb: usize,
    pub nw: usize,
    pub stride: usize,
    /// An upsampled source (its weights f32).
    pub up: bool,
    pub flat: bool,
    pub f16: bool,
    /// Floats per source pixel: `BLOCK`, or `COMPACT_LANES` (stride 2, no upsample).
    pub lanes: usize,
}

/// Every kernel family of one ISA path.
pub(crate) struct Table {
    pub regs_per_v: usize,
    /// Upsampling convs run tiles of one column parity (`Simd16::UP_SHARED_BROADCAST` off).
    pub up_parity_tiles: bool,
    pub conv_menu: &'static [(usize, usize)],
    pub conv_up_menu: &'static [(usize, usize)],
    /// Tiles that also run flat (a task's rows as one run of pixels; not for up sources).
    pub conv_flat_menu: &'static [(usize, usize)],
    /// Channel blocks per tile, in order of preference (measured per ISA).
    pub prefer_blocks: &'static [usize],
    /// Fixed cost of one (input channel, tap) step of a tile, in FMA instructions:
    /// loads and loop overhead, fitted to kernel-bench runs; what the start-up probe
    /// starts from (`Isa::step_overhead`).
    pub step_overhead: usize,
    /// The direct micro-kernel of a [`ConvKey`], where the path has one.
    pub conv_fn: fn(ConvKey) -> Option<ConvRowFn>,
    /// Winograd's micro-kernels, on the (non-upsampling) conv menu.
    /// By (blocks, tiles, tile side).
    pub wino_fn: fn(usize, usize, usize) -> Option<WinoFn>,
    pub maxpool: TaskFn<crate::pool2d::PoolArgs>,
    pub upsample: TaskFn<crate::pool2d::PoolArgs>,
    pub up_gather: TaskFn<crate::conv::up_taps::GatherArgs>,
    pub avgpool: TaskFn<crate::pool2d::PoolArgs>,
    pub pixel_mlp: TaskFn<crate::head::MlpArgs>,
    pub linear: unsafe fn(&crate::linear::LinearArgs),
    pub act: unsafe fn(*mut f32, usize, u8, f32),
    pub fma_probe: unsafe fn(usize) -> f32,
    pub probe_flops_per_iter: usize,
}

pub(crate) struct IsaEntry {
    name: &'static str,
    available: fn() -> bool,
    table: &'static Table,
}

/// Best first. A new path: a file above and one line here.
static REGISTRY: &[IsaEntry] = &[
    #[cfg(target_arch = "x86_64")]
    IsaEntry {
        name: "avx512",
        available: || std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma"),
        table: &avx512::entry::TABLE,
    },
    #[cfg(target_arch = "x86_64")]
    IsaEntry {
        name: "avx2",
        available: || {
            std::is_x86_feature_detected!("avx2")
                && std::is_x86_feature_detected!("fma")
                && std::is_x86_feature_detected!("f16c")
        },
        table: &avx2::entry::TABLE,
    },
    IsaEntry { name: "portable", available: || true, table: &portable::entry::TABLE },
];

/// Environment variable that forces a path: `avx512`, `avx2` or `portable`.
pub const ISA_ENV: &str = "IMAGEMANIP_ISA";

/// An ISA path that this machine can run.
#[derive(Clone, Copy)]
pub struct Isa(&'static IsaEntry);

impl PartialEq for Isa {
    fn eq(&self, o: &Self) -> bool {
        self.0.name == o.0.name
    }
}
impl Eq for Isa {}

impl std::fmt::Debug for Isa {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.0.name)
    }
}

impl Isa {
    /// Every path this build knows, available here or not.
    pub fn known() -> impl Iterator<Item = &'static str> {
        REGISTRY.iter().map(|e| e.name)
    }
    /// Every path this machine can run, best first.
    pub fn available() -> Vec<Isa> {
        REGISTRY.iter().filter(|e| (e.available)()).map(Isa).collect()
    }
    /// The best path this machine can run.
    pub fn best() -> Isa {
        Isa(REGISTRY.iter().find(|e| (e.available)()).expect("the portable path is always available"))
    }
    /// The named path, if this machine can run it.
    pub fn by_name(name: &str) -> Result<Isa, KernelError> {
        let e = REGISTRY.iter().find(|e| e.name == name).ok_or_else(|| {
            KernelError::Isa(format!(
                "unknown ISA path {name:?}; known: {}",
                Isa::known().collect::<Vec<_>>().join(", ")
            ))
        })?;
        if !(e.available)() {
            return Err(KernelError::Isa(format!("ISA path {name:?} is not supported by this CPU")));
        }
        Ok(Isa(e))
    }
    /// `IMAGEMANIP_ISA` if set (an error if it names a path this CPU lacks), else the best.
    pub fn from_env() -> Result<Isa, KernelError> {
        match std::env::var(ISA_ENV) {
            Ok(v) if !v.is_empty() => Isa::by_name(&v),
            _ => Ok(Isa::best()),
        }
    }
    pub fn name(self) -> &'static str {
        self.0.name
    }
    pub(crate) fn table(self) -> &'static Table {
        self.0.table
    }

    /// The conv cost model's fixed cost per step on this CPU, in FMA instructions:
    /// fitted once per process and path by a start-up probe that times two tile widths
    /// (`probe::fit_step_overhead`, about 25 ms; the first pack calls it), since it
    /// differs between cores (the table's 2 was fitted on a Zen 3; a Zen 2 reads 10-16)
    /// and decides the tile widths.
    pub fn step_overhead(self) -> usize {
        static FITTED: [OnceLock<usize>; 3] = [OnceLock::new(), OnceLock::new(), OnceLock::new()];
        let i = REGISTRY.iter().position(|e| std::ptr::eq(e, self.0)).expect("an Isa is a registry entry");
        *FITTED[i].get_or_init(|| crate::probe::fit_step_overhead(self))
    }
}

/// Instantiates every kernel family for one [`Simd16`](crate::simd::Simd16) type,
/// under the given `#[target_feature]` attribute (none for the portable path), and
/// builds its [`Table`]. The conv menus list the (channel blocks, pixels) tiles.
macro_rules! entry_points {
    ($S:ty, $(#[$attr:meta])?,
     conv: [$(($nb:literal, $nw:literal)),* $(,)?],
     conv_up: [$(($unb:literal, $unw:literal)),* $(,)?],
     flat: [$(($fnb:literal, $fnw:literal)),* $(,)?],
     prefer: [$($pb:literal),*],
     overhead: $ov:literal) => {
        pub(crate) mod entry {
            #[allow(unused_imports)]
            use super::*;
            use crate::conv::kernel::{self as ck, ConvRowArgs};
            use crate::isa::{ConvRowFn, Table, WinoFn};

            $(#[$attr])?
            unsafe fn conv_row<const NW: usize, const NB: usize, const ST: usize, const UP: bool, const FLAT: bool, const PIX: usize>(
                a: &ConvRowArgs,
                t: usize,
            ) {
                ck::conv_row::<$S, NW, NB, ST, UP, FLAT, PIX, f32>(a, t)
            }

            $(#[$attr])?
            unsafe fn conv_row_f16<const NW: usize, const NB: usize, const ST: usize, const FLAT: bool, const PIX: usize>(
                a: &ConvRowArgs,
                t: usize,
            ) {
                ck::conv_row::<$S, NW, NB, ST, false, FLAT, PIX, crate::simd::F16>(a, t)
            }

            // A compact source (4 floats a pixel) is the network's input, which only
            // the stride-2 stem reads: those kernels alone are instantiated for it.
            fn conv_fn(k: crate::isa::ConvKey) -> Option<ConvRowFn> {
                const B: usize = crate::BLOCK;
                const C: usize = crate::COMPACT_LANES;
                match (k.nb, k.nw, k.stride, k.up, k.flat, k.f16, k.lanes) {
                    $(
                        ($nb, $nw, 1, false, false, false, B) => Some(conv_row::<$nw, $nb, 1, false, false, B> as ConvRowFn),
                        ($nb, $nw, 2, false, false, false, B) => Some(conv_row::<$nw, $nb, 2, false, false, B> as ConvRowFn),
                        ($nb, $nw, 1, false, false, true, B) => Some(conv_row_f16::<$nw, $nb, 1, false, B> as ConvRowFn),
                        ($nb, $nw, 2, false, false, true, B) => Some(conv_row_f16::<$nw, $nb, 2, false, B> as ConvRowFn),
                        ($nb, $nw, 2, false, false, false, C) => Some(conv_row::<$nw, $nb, 2, false, false, C> as ConvRowFn),
                        ($nb, $nw, 2, false, false, true, C) => Some(conv_row_f16::<$nw, $nb, 2, false, C> as ConvRowFn),
                    )*
                    $(
                        ($fnb, $fnw, 1, false, true, false, B) => Some(conv_row::<$fnw, $fnb, 1, false, true, B> as ConvRowFn),
                        ($fnb, $fnw, 2, false, true, false, B) => Some(conv_row::<$fnw, $fnb, 2, false, true, B> as ConvRowFn),
                        ($fnb, $fnw, 1, false, true, true, B) => Some(conv_row_f16::<$fnw, $fnb, 1, true, B> as ConvRowFn),
                        ($fnb, $fnw, 2, false, true, true, B) => Some(conv_row_f16::<$fnw, $fnb, 2, true, B> as ConvRowFn),
                        ($fnb, $fnw, 2, false, true, false, C) => Some(conv_row::<$fnw, $fnb, 2, false, true, C> as ConvRowFn),
                        ($fnb, $fnw, 2, false, true, true, C) => Some(conv_row_f16::<$fnw, $fnb, 2, true, C> as ConvRowFn),
                    )*
                    $( ($unb, $unw, 1, true, false, false, B) => Some(conv_row::<$unw, $unb, 1, true, false, B> as ConvRowFn), )*
                    _ => None,
                }
            }

            $(#[$attr])?
            unsafe fn wino_row<const M: usize, const NW: usize, const NB: usize>(
                a: &crate::conv::winograd::WinoArgs,
                t: usize,
            ) {
                crate::conv::winograd::tile_row::<$S, M, NW, NB>(a, t)
            }

            fn wino_fn(nb: usize, nw: usize, m: usize) -> Option<WinoFn> {
                match (nb, nw, m) {
                    $(
                        ($nb, $nw, 2) => Some(wino_row::<2, $nw, $nb> as WinoFn),
                        ($nb, $nw, 4) => Some(wino_row::<4, $nw, $nb> as WinoFn),
                    )*
                    _ => None,
                }
            }

            $(#[$attr])?
            unsafe fn maxpool(a: &crate::pool2d::PoolArgs, t: usize) { crate::pool2d::maxpool_task::<$S>(a, t) }
            $(#[$attr])?
            unsafe fn upsample(a: &crate::pool2d::PoolArgs, t: usize) { crate::pool2d::upsample_task::<$S>(a, t) }
            $(#[$attr])?
            unsafe fn up_gather(a: &crate::conv::up_taps::GatherArgs, t: usize) {
                crate::conv::up_taps::gather_task::<$S>(a, t)
            }
            $(#[$attr])?
            unsafe fn avgpool(a: &crate::pool2d::PoolArgs, t: usize) { crate::pool2d::avgpool_task::<$S>(a, t) }
            $(#[$attr])?
            unsafe fn pixel_mlp(a: &crate::head::MlpArgs, t: usize) { crate::head::pixel_mlp_row::<$S>(a, t) }
            $(#[$attr])?
            unsafe fn linear(a: &crate::linear::LinearArgs) { crate::linear::linear::<$S>(a) }
            $(#[$attr])?
            unsafe fn act(p: *mut f32, n: usize, kind: u8, slope: f32) { crate::act::act_slice::<$S>(p, n, kind, slope) }
            $(#[$attr])?
            unsafe fn fma_probe(iters: usize) -> f32 { crate::probe::fma_chains::<$S>(iters) }

            pub(crate) static TABLE: Table = Table {
                regs_per_v: <$S as crate::simd::Simd16>::REGS_PER_V,
                up_parity_tiles: !<$S as crate::simd::Simd16>::UP_SHARED_BROADCAST,
                conv_menu: &[$(($nb, $nw)),*],
                conv_up_menu: &[$(($unb, $unw)),*],
                conv_flat_menu: &[$(($fnb, $fnw)),*],
                prefer_blocks: &[$($pb),*],
                step_overhead: $ov,
                conv_fn,
                wino_fn,
                maxpool,
                upsample,
                up_gather,
                avgpool,
                pixel_mlp,
                linear,
                act,
                fma_probe,
                probe_flops_per_iter: <$S as crate::simd::Simd16>::PROBE_CHAINS * 16 * 2,
            };
        }
    };
}
pub(crate) use entry_points;
