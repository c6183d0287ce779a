//! After the plan and the pipeline are built, forward passes and whole two-view
//! pipeline runs (global prior, candidates, refine with fusion, act with 100
//! proposals, D2's map) allocate and free nothing, on any thread (2 workers). Built with
//! `harness = false`: no libtest threads allocate meanwhile.

mod support;
use imagemanip_kernels::Isa;
use imagemanip_runtime::geometry::{pose_from_matrix, Intrinsics};
use imagemanip_runtime::input::Frame;
use imagemanip_runtime::pipeline::Pipeline;
use imagemanip_runtime::plan::TwoViewPlan;
use imagemanip_tests::alloc_count::{self, CountingAlloc};
use nalgebra::Matrix4;

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

fn main() {
    let w = support::fixture_weights();
    let h = w.config.input_hw[0];
    let x: Vec<f32> = (0..3 * h * h).map(|i| (i % 17) as f32 / 17.0 - 0.5).collect();
    for isa in Isa::available() {
        let mut plan = TwoViewPlan::new(&w, isa, 2).unwrap();
        plan.set_input(&x).unwrap();
        plan.forward().unwrap();
        let before = alloc_count::count();
        alloc_count::start();
        for _ in 0..20 {
            plan.set_input(&x).unwrap();
            plan.forward().unwrap();
        }
        alloc_count::stop();
        let n = alloc_count::count() - before;
        assert_eq!(n, 0, "{}: {n} allocations or frees in 20 forward passes", isa.name());
        println!("test single_view_plan_allocates_nothing[{}] ... ok", isa.name());

        // The whole pipeline on u8 frames of another size, two poses 30 cm apart.
        let (fw, fh) = (96usize, 72usize);
        let img: Vec<u8> = (0..fw * fh * 3).map(|i| ((i * 2654435761) >> 7) as u8).collect();
        let img2: Vec<u8> = img.iter().rev().copied().collect();
        let k = Intrinsics { fx: 80.0, fy: 80.0, cx: 48.0, cy: 36.0 };
        let pose1 = Matrix4::new(0.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0);
        let mut pose2 = pose1;
        pose2[(1, 3)] = 0.3;
        let (pose1, pose2) = (pose_from_matrix(&pose1).unwrap(), pose_from_matrix(&pose2).unwrap());
        let c = &w.config;
        let z: Vec<f32> = (0..c.num_proposals * c.z_dim).map(|i| ((i % 7) as f32 - 3.0) * 0.3).collect();
        let mut pipe = Pipeline::new(plan, 5.0);
        let (f1, f2) = (Frame::new(&img, fw, fh, 3 * fw).unwrap(), Frame::new(&img2, fw, fh, 3 * fw).unwrap());
        let run = |pipe: &mut Pipeline| {
            pipe.global_prior(&f1, &k, &pose1).unwrap();
            pipe.refine(&f2, &k, &pose2).unwrap();
            let act = pipe.act_with(&z).unwrap();
            // D2's map, as a recording asks for it after the decision.
            pipe.map_depth2().unwrap();
            act
        };
        let first = run(&mut pipe);
        let before = alloc_count::count();
        alloc_count::start();
        for _ in 0..5 {
            assert_eq!(run(&mut pipe), first);
        }
        alloc_count::stop();
        let n = alloc_count::count() - before;
        assert_eq!(n, 0, "{}: {n} allocations or frees in 5 two-view pipeline runs", isa.name());
        // View 2 sees part of view 1: some levels fuse a gathered row, others all tokens.
        let fused: Vec<(usize, usize)> =
            pipe.fusion.matches.iter().map(|m| (m.iter().filter(|&&t| t >= 0).count(), m.len())).collect();
        assert!(fused.iter().any(|&(n, all)| n > 0 && n < all), "{}: no level fused in part: {fused:?}", isa.name());
        assert!(fused.iter().any(|&(n, all)| n == all), "{}: no level fused whole: {fused:?}", isa.name());
        println!("test two_view_pipeline_allocates_nothing[{}] ... ok", isa.name());
    }
    println!("test result: ok. 2 passed; 0 failed; 0 ignored; 0 measured; 0 filtered out");
}
