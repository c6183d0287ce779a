use imagemanip_sim::episode::{Episode, EpisodeSpec};
use imagemanip_sim::{policy, Category, Task};
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let cat = Category::parse(&args[1]).unwrap();
    let task = if args[2] == "push" { Task::Push } else { Task::Pull };
    let n: u64 = args[3].parse().unwrap();
    let long = args.get(4).is_some_and(|a| a == "long");
    let mut ok = 0;
    for seed in 0..n {
        let t = std::time::Instant::now();
        let mut e = match Episode::new(EpisodeSpec { task, category: cat, seed, long, image: 256 }) {
            Ok(e) => e,
            Err(err) => {
                println!("seed {seed}: setup {err}");
                continue;
            }
        };
        if seed == 0 {
            let c = e.capture().unwrap();
            std::fs::write("/tmp/view.ppm", [format!("P6 256 256 255\n").into_bytes(), c.rgb.clone()].concat())
                .unwrap();
            let lab: Vec<u8> = c.labels.iter().flat_map(|&l| [l * 80, l * 80, l * 80]).collect();
            std::fs::write("/tmp/labels.ppm", [format!("P6 256 256 255\n").into_bytes(), lab].concat()).unwrap();
        }
        let truth = e.world.borrow().truth();
        if std::env::var("DBG").is_ok() {
            println!("q0 {:?}", e.world.borrow().q().as_slice());
        }
        let a = policy::oracle(&truth, task, long);
        match e.execute(&a) {
            Ok((_o, r)) => {
                ok += r.success as u32;
                println!(
                    "seed {seed}: {} disp {:.4} contact {} stop {} steps {} ({:.2?}) handle {:?}",
                    r.success,
                    r.displacement,
                    r.contact,
                    r.stop,
                    r.steps,
                    t.elapsed(),
                    truth.handle.is_some()
                );
            }
            Err(err) => println!("seed {seed}: exec {err}"),
        }
    }
    println!("success {ok}/{n}");
}
