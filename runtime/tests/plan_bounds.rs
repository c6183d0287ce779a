//! A configuration's input size sizes the plan's memory: one too large is refused with
//! the memory it would need, before anything is allocated (a 4096x4096 input would
//! otherwise take ~8 GiB beside the 1 kHz arm process).

mod support;
use imagemanip_kernels::Isa;
use imagemanip_runtime::plan::TwoViewPlan;

#[test]
fn an_input_size_whose_plan_exceeds_the_memory_bound_is_refused_with_its_memory() {
    let mut w = support::fixture_weights();
    let isa = Isa::from_env().unwrap();
    assert!(TwoViewPlan::new(&w, isa, 1).is_ok(), "the fixture's own size plans");
    w.config.input_hw = [4096, 4096];
    let t = std::time::Instant::now();
    let e = TwoViewPlan::new(&w, isa, 1).err().expect("refused").to_string();
    assert!(e.contains("4096x4096") && e.contains("MiB") && e.contains("1024 MiB allowed"), "{e}");
    assert!(t.elapsed() < std::time::Duration::from_secs(10), "refused before allocating");
}
