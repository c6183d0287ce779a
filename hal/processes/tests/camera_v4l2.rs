//! The camera process on the v4l2 backend without a device (this machine has none):
//! it exits non-zero with an error naming the device node, before publishing anything.

use std::process::Command;

#[test]
fn a_missing_v4l2_device_is_a_clear_error() {
    let dir = std::env::temp_dir().join(format!("imagemanip-v4l2-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = imagemanip_link::config::DEFAULT
        .replacen("backend = \"sim\"\nfolder", "backend = \"v4l2\"\nfolder", 1)
        .replacen("intrinsics = [0.0, 0.0, 0.0, 0.0]", "intrinsics = [615.0, 615.0, 320.0, 240.0]", 1)
        .replacen("device = \"/dev/video4\"", "device = \"/dev/imagemanip-no-such-video\"", 1);
    let path = dir.join("v4l2.toml");
    std::fs::write(&path, config).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_imagemanip-camera"))
        .args([
            "--config".as_ref(),
            path.as_os_str(),
            "--prefix".as_ref(),
            format!("v4l2test-{}", std::process::id()).as_ref(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("camera.device /dev/imagemanip-no-such-video"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
