//! The `pacoh` binary end to end: exit codes, one-line errors, deterministic output, nothing half-written.

use std::path::PathBuf;

mod common;
use common::{ok, one_error_line, pacoh, s};

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("pacoh-cli-tests-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn build_inspect_predict() {
    let d = dir();
    let a = d.join("a.img");
    let b = d.join("b.img");
    for p in [&a, &b] {
        let o = pacoh(&[
            "build-image",
            "--random",
            "--seed",
            "5",
            "--out",
            p.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{o:?}");
    }
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());

    let o = pacoh(&["inspect", a.to_str().unwrap()]);
    assert!(o.status.success());
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(
        text.contains("valid PACOH model image") && text.contains("8→2×32→6"),
        "{text}"
    );

    let o = pacoh(&["inspect", "--json", a.to_str().unwrap()]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["arch"]["width"], 32);
    assert_eq!(
        v["macs_per_ensemble_forward"],
        9 * (8 * 32 + 32 * 32 + 32 * 6)
    );
    assert_eq!(v["total_bytes"], std::fs::metadata(&a).unwrap().len());

    let o = pacoh(&[
        "predict",
        "--json",
        a.to_str().unwrap(),
        "--input",
        "0,0,0,0,0,0,-1,1",
    ]);
    assert!(o.status.success(), "{o:?}");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["mean"].as_array().unwrap().len(), 6);
    assert!(
        v["epistemic_std"]
            .as_array()
            .unwrap()
            .iter()
            .all(|s| s.as_f64().unwrap() > 0.0)
    );

    let err = one_error_line(&pacoh(&["predict", a.to_str().unwrap(), "--input", "1,2"]));
    assert!(err.contains("takes 8 inputs"), "{err}");
    let err = one_error_line(&pacoh(&[
        "predict",
        a.to_str().unwrap(),
        "--input",
        "1,x,3,4,5,6,7,8",
    ]));
    assert!(err.contains("not a number"), "{err}");
}

#[test]
fn invalid_images_give_one_line_and_status_1() {
    let d = dir();
    let a = d.join("c.img");
    assert!(
        pacoh(&["build-image", "--random", "--out", a.to_str().unwrap()])
            .status
            .success()
    );
    let mut bytes = std::fs::read(&a).unwrap();
    bytes[500] ^= 0x80;
    let bad = d.join("bad.img");
    std::fs::write(&bad, &bytes).unwrap();
    let err = one_error_line(&pacoh(&["inspect", bad.to_str().unwrap()]));
    assert!(err.contains("CRC mismatch"), "{err}");
    std::fs::write(&bad, b"hello").unwrap();
    let err = one_error_line(&pacoh(&["inspect", bad.to_str().unwrap()]));
    assert!(err.contains("bad magic"), "{err}");
    let err = one_error_line(&pacoh(&[
        "inspect",
        d.join("missing.img").to_str().unwrap(),
    ]));
    assert!(err.contains("cannot read"), "{err}");
}

#[test]
fn build_image_writes_the_integer_copy_and_the_target() {
    let d = tempfile::tempdir().unwrap();
    let img = d.path().join("int.img");
    let o = pacoh(&[
        "build-image",
        "--random",
        "--integer",
        "--target",
        "cortex-m7",
        "--out",
        img.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{o:?}");
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(
        text.contains("format version 4") && text.contains("cortex-m7"),
        "{text}"
    );
    let bytes = std::fs::read(&img).unwrap();
    let m = pacoh_core::ModelImage::parse(&bytes).unwrap();
    assert_eq!(m.version(), 4);
    assert_eq!(m.target(), Some(2));
    assert_eq!(m.quant().map(<[u8]>::len), Some(9 * 3952));
    let o = pacoh(&["inspect", img.to_str().unwrap()]);
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(
        text.contains("integer-ensemble") && text.contains("(target)"),
        "{text}"
    );
    // `predict` shows the integer copy's prediction beside the f32 one: close, not equal.
    let o = pacoh(&[
        "predict",
        "--json",
        img.to_str().unwrap(),
        "--input",
        "0.1,0.2,0.3,0.4,0.5,0.6,-0.5,0.5",
    ]);
    assert!(o.status.success(), "{o:?}");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let values = |x: &serde_json::Value| -> Vec<f64> {
        x.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let (f, q) = (values(&v["mean"]), values(&v["integer"]["mean"]));
    assert_eq!(q.len(), 6);
    assert!(
        f.iter().zip(&q).all(|(a, b)| (a - b).abs() < 0.01),
        "{f:?} {q:?}"
    );
    assert_ne!(f, q);
    // A tanh ensemble has no integer copy; an unknown target is named; nothing is written.
    let never = d.path().join("never.img");
    let err = one_error_line(&pacoh(&[
        "build-image",
        "--random",
        "--activation",
        "tanh",
        "--integer",
        "--out",
        never.to_str().unwrap(),
    ]));
    assert!(err.contains("ReLU"), "{err}");
    let err = one_error_line(&pacoh(&[
        "build-image",
        "--random",
        "--target",
        "cortex-m0",
        "--out",
        never.to_str().unwrap(),
    ]));
    assert!(
        err.contains("cortex-m0") && err.contains("cortex-m7"),
        "{err}"
    );
    // A 2×64 image with its integer copy would not fit a car's model slot.
    let err = one_error_line(&pacoh(&[
        "build-image",
        "--random",
        "--arch",
        "car-2x64",
        "--integer",
        "--out",
        never.to_str().unwrap(),
    ]));
    assert!(err.contains("model slot"), "{err}");
    assert!(!never.exists());
}

#[test]
fn bad_options_leave_nothing_behind() {
    let d = dir();
    let out = d.join("never.img");
    let err = one_error_line(&pacoh(&[
        "build-image",
        "--random",
        "--arch",
        "car-9x9",
        "--out",
        out.to_str().unwrap(),
    ]));
    assert!(err.contains("car-2x32"), "{err}");
    let err = one_error_line(&pacoh(&[
        "build-image",
        "--random",
        "--aleatoric-std",
        "-1",
        "--out",
        out.to_str().unwrap(),
    ]));
    assert!(err.contains("aleatoric"), "{err}");
    assert!(!out.exists());
    let o = pacoh(&["build-image", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(!out.exists());
}

#[test]
fn inspect_and_predict_name_the_kind_of_file_they_were_given() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let logs = d.join("logs");
    let log = common::zero_car_log(&logs, 10);
    let out = ok(&pacoh(&["inspect", s(&log)]));
    assert!(
        out.contains("transition log of plant car, task default, 10 records"),
        "{out}"
    );
    let e = one_error_line(&pacoh(&["predict", s(&log), "--input", "0"]));
    assert!(e.contains("is a transition log"), "{e}");
    let post = d.join("post.pacoh");
    let cfg = d.join("car.toml");
    std::fs::write(&cfg, common::SMALL_CAR).unwrap();
    ok(&pacoh(&[
        "adapt",
        "--data",
        s(&logs),
        "--out",
        s(&post),
        "--config",
        s(&cfg),
        "--iterations",
        "2",
    ]));
    let e = one_error_line(&pacoh(&["predict", s(&post), "--input", "0"]));
    assert!(
        e.contains("is a posterior file") && e.contains("build-image --model"),
        "{e}"
    );
    // A truncated log says so.
    let bytes = std::fs::read(&log).unwrap();
    let cut = d.join("cut.pcohlog");
    std::fs::write(&cut, &bytes[..bytes.len() - 5]).unwrap();
    let e = one_error_line(&pacoh(&["inspect", s(&cut)]));
    assert!(e.contains("truncated"), "{e}");
}

#[test]
fn a_port_that_never_answers_is_named_busy_or_off() {
    let dir = tempfile::tempdir().unwrap();
    let sock = dir.path().join("busy.sock");
    // Something holds the socket and reads every request, but the answers go elsewhere.
    let listener = std::os::unix::net::UnixListener::bind(&sock).unwrap();
    let holder = std::thread::spawn(move || {
        let (mut c, _) = listener.accept().unwrap();
        let mut sink = Vec::new();
        let _ = std::io::Read::read_to_end(&mut c, &mut sink);
    });
    let o = pacoh(&[
        "status",
        "--port",
        s(&sock),
        "--timeout",
        "0.05",
        "--retries",
        "1",
    ]);
    let e = one_error_line(&o);
    assert!(e.contains("not one byte") && e.contains("busy"), "{e}");
    holder.join().unwrap();
}

#[test]
fn inspect_shows_a_grbal_image() {
    let dir = tempfile::tempdir().unwrap();
    let img = dir.path().join("grbal.img");
    let car = pacoh_core::device::presets::Preset::by_name("car-2x32").unwrap();
    let bytes = pacoh_learn::formats::images::random_grbal_image(
        &car.arch(pacoh_core::Activation::Tanh),
        4,
        0.0025,
        48,
    )
    .unwrap();
    std::fs::write(&img, bytes).unwrap();
    let text = ok(&pacoh(&["inspect", s(&img)]));
    let params = 8 * 32 + 32 + 32 * 32 + 32 + 32 * 6 + 6;
    let macs = 8 * 32 + 32 * 32 + 32 * 6;
    for want in [
        "format version 3".to_string(),
        "firmware preset: car-2x32".to_string(),
        "section 4 (grbal): 8 bytes".to_string(),
        "GrBAL          one network adapted on the last M = 48 transitions with step α = 0.0025"
            .to_string(),
        format!(
            "network 8→2×32→6 tanh (delta-state), {params} parameters, {macs} MACs per forward"
        ),
    ] {
        assert!(text.contains(&want), "{want:?} not in\n{text}");
    }
    let v: serde_json::Value =
        serde_json::from_str(&ok(&pacoh(&["inspect", "--json", s(&img)]))).unwrap();
    assert_eq!(v["version"], 3);
    assert_eq!(v["arch"]["firmware_preset"], "car-2x32");
    assert_eq!(v["grbal"]["window"], 48);
    assert_eq!(v["grbal"]["inner_lr"].as_f64().unwrap() as f32, 0.0025);
    assert_eq!(v["grbal"]["network"]["width"], 32);
    assert_eq!(v["grbal"]["network"]["activation"], "tanh");
    assert_eq!(v["grbal"]["network"]["params"], params);
    assert_eq!(v["grbal"]["network"]["macs"], macs);
    assert!(v["actor"].is_null());
    // A planning image has no GrBAL section.
    let plain = dir.path().join("plain.img");
    ok(&pacoh(&[
        "build-image",
        "--random",
        "--seed",
        "2",
        "--out",
        s(&plain),
    ]));
    let v: serde_json::Value =
        serde_json::from_str(&ok(&pacoh(&["inspect", "--json", s(&plain)]))).unwrap();
    assert!(v["grbal"].is_null());
    assert!(!ok(&pacoh(&["inspect", s(&plain)])).contains("GrBAL"));
}
