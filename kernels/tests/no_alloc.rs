//! After set-up, kernel calls allocate and free nothing, on any thread (the pool's
//! workers included). Built with `harness = false`: no test harness threads exist
//! in this process to allocate while the counter is on.

use imagemanip_kernels::*;
use imagemanip_tests::alloc_count::{self, CountingAlloc};

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

fn kernel_calls_allocate_nothing() {
    for isa in Isa::available() {
        let k = Kernels::new(isa);
        let pool = ThreadPool::new(2);
        let w = vec![0.01f32; 64 * 96 * 9];
        let plain = PackedConv::pack(isa, &ConvSpec::new(64, 64, 3, 1, 1, Act::Relu), &w[..64 * 64 * 9], None).unwrap();
        let up_spec = ConvSpec {
            sources: vec![SourceSpec { channels: 64, upsample: true }, SourceSpec { channels: 32, upsample: false }],
            ..ConvSpec::new(96, 64, 3, 1, 1, Act::Relu)
        };
        let up = PackedConv::pack(isa, &up_spec, &w, None).unwrap();
        let wino_spec = ConvSpec::new(64, 64, 3, 1, 1, Act::Relu);
        let wino = PackedConv::pack_with(isa, &wino_spec, &w[..64 * 64 * 9], None, None, ConvAlgo::Winograd).unwrap();
        let wino4 = PackedConv::pack_with(isa, &wino_spec, &w[..64 * 64 * 9], None, None, ConvAlgo::Winograd4).unwrap();
        let taps = PackedUpTaps::pack(isa, (64, 32), &w[..32 * 64 * 9], (None, &[0.0; 32]), Act::Relu, false).unwrap();
        let mut z = Tensor::zeros(Shape::new(taps.z_channels(), 16, 16, 0));
        let x = Tensor::zeros(Shape::new(64, 32, 32, 1));
        let small = Tensor::zeros(Shape::new(64, 16, 16, 1));
        let skip = Tensor::zeros(Shape::new(32, 32, 32, 1));
        let mut skip_out = Tensor::zeros(Shape::new(32, 32, 32, 1));
        let mut y = Tensor::zeros(Shape::new(64, 32, 32, 1));
        let mut cat = Tensor::zeros(Shape::new(128, 32, 32, 1));
        let mut pooled = Tensor::zeros(Shape::new(64, 16, 16, 1));
        let mut gap = vec![0.0; 64];
        let (w1, b1, w2) = (vec![0.1; 64 * 16], vec![0.0; 64], vec![0.1; 64]);
        let heads = [
            HeadWeights { w1: &w1, b1: &b1, w2: &w2, b2: 0.0, act: HeadAct::Softplus },
            HeadWeights { w1: &w1, b1: &b1, w2: &w2, b2: 0.0, act: HeadAct::Sigmoid },
        ];
        let mlp = PackedPixelMlp::pack(16, 64, 0.01, &heads).unwrap();
        let p = Tensor::zeros(Shape::new(16, 32, 32, 1));
        let (mut d, mut a) = (vec![0.0; 32 * 32], vec![0.0; 32 * 32]);
        let lin = PackedLinear::pack(26, 128, &vec![0.01; 26 * 128], &[0.0; 128], LinearAct::Leaky(0.01)).unwrap();
        let xs = vec![0.5f32; 100 * 26];
        let mut ys = vec![0.0f32; 100 * 128];
        let six = [1.0f32, 0.0, 0.0, 0.0, 1.0, 0.0].repeat(100);
        let mut rots = vec![0.0f32; 900];

        let mut run = || {
            k.conv2d(&pool, &plain, &[x.view()], Some(x.view()), y.view_mut()).unwrap();
            k.conv2d(&pool, &up, &[small.view(), skip.view()], None, cat.view_mut().channels(64, 64).unwrap()).unwrap();
            k.conv2d(&pool, &wino, &[x.view()], Some(x.view()), y.view_mut()).unwrap();
            k.conv2d(&pool, &wino4, &[x.view()], Some(x.view()), y.view_mut()).unwrap();
            k.up_taps(&pool, &taps, small.view(), z.view_mut(), Some(skip.view()), skip_out.view_mut()).unwrap();
            k.maxpool3x3s2(&pool, y.view(), pooled.view_mut()).unwrap();
            k.upsample2x(&pool, pooled.view(), y.view_mut()).unwrap();
            k.global_avg_pool(&pool, y.view(), &mut gap).unwrap();
            k.pixel_mlp(&pool, &mlp, p.view(), &mut [&mut d, &mut a]).unwrap();
            k.linear(&lin, &xs, 26, 100, &mut ys, 128).unwrap();
            k.sigmoid(&mut ys);
            k.softplus(&mut d);
            rotations_from_6d(&six, &mut rots).unwrap();
        };
        run(); // warm-up: first-touch, lazily initialised runtime state
        let before = alloc_count::count();
        alloc_count::start();
        for _ in 0..50 {
            run();
        }
        alloc_count::stop();
        assert_eq!(alloc_count::count() - before, 0, "{}: kernel calls allocated or freed", isa.name());
    }
}

fn main() {
    kernel_calls_allocate_nothing();
    // The summary line in libtest's format, so that scripts/test.sh counts it.
    println!("test kernel_calls_allocate_nothing ... ok");
    println!("test result: ok. 1 passed; 0 failed; 0 ignored; 0 measured; 0 filtered out");
}
