//! Auto's Winograd weights within a budget. Per conv, auto takes the tile whose time,
//! with its weights' read charged, pays (`imagemanip_kernels::AutoCosts`); F(4x4) packs
//! 36 f32 taps where direct-f16 keeps 9 in f16, so a path that takes it on many convs
//! grows the process (AVX2 at 256x256 on Zen 5: 116 MiB of packed weights, peak RSS
//! 211 MB, against 57 MiB and 164 MB on AVX-512; docs/PERFORMANCE.md). So the pack
//! caps tiles, shape by shape, until Winograd's weights add at most a budget over
//! direct's, each time giving up the tile that saves the most bytes per second lost.

use imagemanip_kernels::{auto_costs, AutoCosts, ConvSpec, Isa};
use std::collections::HashMap;

/// What Winograd's packed weights may add over direct's (direct-f16 where the weights
/// are exactly f16), in bytes: with the 256x256 arena (38 MiB) and the load-time copy of
/// the weights it keeps that process under 200 MB (ONNX Runtime's takes 210-240);
/// AVX-512's choice at 256x256 on Zen 5 adds 27.6 MiB and is not capped.
pub const WINOGRAD_EXTRA_BYTES: usize = 32 << 20;

/// One conv the pack resolves: its spec, output size and whether its weights are
/// exactly f16.
pub struct Site {
    pub spec: ConvSpec,
    pub out_hw: (usize, usize),
    pub f16: bool,
}

/// The key of a conv shape at an output size (the same shape at the same size is timed
/// once and takes one algorithm).
pub fn key(spec: &ConvSpec, out_hw: (usize, usize)) -> String {
    format!("{spec:?} {out_hw:?}")
}

/// Per conv shape, the largest tile side auto may take (absent: any), so that the
/// Winograd weights of `sites` add at most `budget` bytes over direct's.
pub fn tile_caps(isa: Isa, sites: &[Site], budget: usize) -> HashMap<String, usize> {
    let mut shapes: Vec<ConvShape> = Vec::new();
    for s in sites {
        let k = key(&s.spec, s.out_hw);
        match shapes.iter_mut().find(|x| x.key == k) {
            Some(x) => x.count += 1,
            None => {
                if let Some(costs) = auto_costs(isa, &s.spec, s.out_hw) {
                    let f16 = s.f16 && !s.spec.has_upsample();
                    shapes.push(ConvShape {
                        key: k,
                        count: 1,
                        direct_bytes: costs.direct.1 / (1 + f16 as usize),
                        costs,
                    });
                }
            }
        }
    }
    caps_within(&shapes, budget)
}

/// A conv shape's costs and how often it occurs.
struct ConvShape {
    key: String,
    count: usize,
    costs: AutoCosts,
    /// Its direct packing's bytes; where f16 applies, half of f32's (the bias and the
    /// f16 path's scale are not halved, so Winograd's extra is counted a little high).
    direct_bytes: usize,
}

impl ConvShape {
    /// What auto takes under `cap`, the bytes that adds over direct, and its time.
    fn under(&self, cap: usize) -> (Option<usize>, f64, f64) {
        let m = self.costs.choice(cap);
        let extra = m.map_or(0.0, |m| self.costs.bytes(Some(m)) as f64 - self.direct_bytes as f64);
        (m, extra * self.count as f64, self.costs.expected(m) * self.count as f64)
    }
}

/// The greedy: while over budget, cap the shape whose next smaller choice saves the
/// most bytes per second it costs.
fn caps_within(shapes: &[ConvShape], budget: usize) -> HashMap<String, usize> {
    let mut caps = vec![usize::MAX; shapes.len()];
    loop {
        let extra: f64 = shapes.iter().zip(&caps).map(|(s, &c)| s.under(c).1).sum();
        if extra <= budget as f64 {
            break;
        }
        let step = |i: usize| -> Option<(usize, f64)> {
            let (m, bytes, time) = shapes[i].under(caps[i]);
            let smaller = m? - 1;
            let (_, bytes2, time2) = shapes[i].under(smaller);
            // Seconds lost per byte saved; a step that saves nothing is not one.
            (bytes2 < bytes).then(|| (smaller, (time2 - time).max(0.0) / (bytes - bytes2)))
        };
        let best = (0..shapes.len()).filter_map(|i| step(i).map(|(c, r)| (i, c, r))).min_by(|a, b| a.2.total_cmp(&b.2));
        match best {
            Some((i, cap, _)) => caps[i] = cap,
            None => break,
        }
    }
    shapes.iter().zip(caps).filter(|(_, c)| *c != usize::MAX).map(|(s, c)| (s.key.clone(), c)).collect()
}

#[cfg(test)]
mod tests {
    use super::{caps_within, ConvShape};
    use imagemanip_kernels::{AutoCosts, TileCost};

    fn shape(key: &str, count: usize, direct: f64, tiles: &[(usize, f64, usize)]) -> ConvShape {
        let tiles = tiles.iter().map(|&(side, seconds, bytes)| TileCost { side, seconds, read: 0.0, bytes }).collect();
        ConvShape {
            key: key.into(),
            count,
            costs: AutoCosts { direct: (direct, 100), tiles, cores: 1 },
            direct_bytes: 50,
        }
    }

    #[test]
    fn within_budget_nothing_is_capped() {
        let s = [shape("a", 2, 1.0, &[(2, 0.6, 200), (4, 0.4, 500)])];
        // F(4x4) on both: 2 x (500 - 50) extra.
        assert!(caps_within(&s, 900).is_empty());
    }

    #[test]
    fn the_cheapest_bytes_are_given_up_first() {
        // a: F(4x4) -> F(2x2) saves 300 B for 0.2 s; b: 300 B for 0.01 s.
        let s =
            [shape("a", 1, 1.0, &[(2, 0.6, 200), (4, 0.4, 500)]), shape("b", 1, 1.0, &[(2, 0.5, 200), (4, 0.49, 500)])];
        // b's F(4x4) is not 5% better than its F(2x2): b takes F(2x2) (150 extra), a F(4x4) (450).
        assert!(caps_within(&s, 600).is_empty());
        let s =
            [shape("a", 1, 1.0, &[(2, 0.6, 200), (4, 0.4, 500)]), shape("b", 1, 1.0, &[(2, 0.5, 200), (4, 0.3, 500)])];
        // 900 extra; giving up b's F(4x4) costs 0.2 s as a's does: a tie goes to the first.
        let caps = caps_within(&s, 600);
        assert_eq!(caps.len(), 1);
        let s =
            [shape("a", 1, 1.0, &[(2, 0.6, 200), (4, 0.4, 500)]), shape("b", 1, 1.0, &[(2, 0.35, 200), (4, 0.3, 500)])];
        assert_eq!(caps_within(&s, 600).get("b"), Some(&3), "b loses 0.05 s for 300 B, a 0.2");
        assert_eq!(caps_within(&s, 100).len(), 2, "both capped");
        assert_eq!(caps_within(&s, 0).values().copied().collect::<Vec<_>>(), vec![1, 1], "all direct");
    }

    #[test]
    fn a_shape_counts_as_often_as_it_occurs() {
        let s = [shape("a", 3, 1.0, &[(2, 0.6, 200)]), shape("b", 1, 1.0, &[(2, 0.5, 200)])];
        // a saves 3 x 150 B for 3 x 0.4 s (0.0027 s a byte), b 150 B for 0.5 s (0.0033).
        assert_eq!(caps_within(&s, 200).get("a"), Some(&1));
        assert_eq!(caps_within(&s, 200).get("b"), None);
    }
}
