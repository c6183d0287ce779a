//! After the plan is built, forward passes allocate and free nothing, on any thread
//! (2 workers). Built with `harness = false`: no libtest threads allocate meanwhile.

use imagemanip_kernels::Isa;
use imagemanip_runtime::plan::SingleViewPlan;
use imagemanip_tests::alloc_count::{self, CountingAlloc};
use imagemanip_weights::{check, checkpoint};
use std::path::Path;

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

fn main() {
    let fx = Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/fixtures");
    let mut raw = checkpoint::read(&fx.join("small.pth"), &fx.join("small.config.json")).unwrap();
    raw.trained = Some(false);
    let w = check::check(raw, false).unwrap();
    let h = w.config.input_hw[0];
    let x: Vec<f32> = (0..3 * h * h).map(|i| (i % 17) as f32 / 17.0 - 0.5).collect();
    for isa in Isa::available() {
        let mut plan = SingleViewPlan::new(&w, isa, 2).unwrap();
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
    }
    println!("test result: ok. 1 passed; 0 failed; 0 ignored; 0 measured; 0 filtered out");
}
