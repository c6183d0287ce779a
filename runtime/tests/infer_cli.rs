//! `imagemanip infer` on image files: every promised output, well-formed.

use std::process::Command;

#[test]
fn infer_writes_maps_pictures_candidates_and_the_action() {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = std::env::temp_dir().join(format!("imagemanip-infer-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scene = |shift: u32| {
        image::RgbImage::from_fn(120, 90, move |x, y| {
            let x = x.wrapping_sub(shift);
            if (40..80).contains(&x) && (10..80).contains(&y) {
                image::Rgb([160, 110, 60])
            } else {
                image::Rgb([200 - y as u8, 190, 210])
            }
        })
    };
    let (i1, i2) = (dir.join("v1.png"), dir.join("v2.png"));
    scene(0).save(&i1).unwrap();
    scene(4).save(&i2).unwrap();
    let out = dir.join("out");
    let weights = root.join("weights/fixtures/small.safetensors");
    let o = Command::new(env!("CARGO_BIN_EXE_imagemanip"))
        .args([
            "infer",
            "--weights",
            weights.to_str().unwrap(),
            "--image",
            i1.to_str().unwrap(),
            "--image2",
            i2.to_str().unwrap(),
        ])
        .args(["--pose2", "1,0,0,0.01,0,1,0,0,0,0,1,0,0,0,0,1", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["D1.npy", "A1.npy", "D2.npy", "A2.npy"] {
        let b = std::fs::read(out.join(f)).unwrap();
        assert!(b.starts_with(b"\x93NUMPY") && b.len() > 64 * 64 * 4, "{f}");
    }
    for f in ["D1.png", "A1.png", "D2.png", "A2.png"] {
        let img = image::open(out.join(f)).unwrap();
        assert_eq!((img.width(), img.height()), (64, 64), "{f}");
    }
    let prior: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("prior.json")).unwrap()).unwrap();
    assert_eq!(prior["candidates"].as_array().unwrap().len(), 9);
    let action: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("action.json")).unwrap()).unwrap();
    assert_eq!(action["rotation_rows"].as_array().unwrap().len(), 3);
    assert!(action["score"].as_f64().unwrap() >= 0.0);
    // A missing image is an error, not a panic.
    let o = Command::new(env!("CARGO_BIN_EXE_imagemanip"))
        .args([
            "infer",
            "--weights",
            weights.to_str().unwrap(),
            "--image",
            dir.join("nope.png").to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    std::fs::remove_dir_all(&dir).unwrap();
}
