//! The virtual MCU refuses what the firmware refuses: an image of another architecture than the one its
//! firmware is built for (the serial-link firmware: car-2x32, ReLU), or of other dimensions than the plant's,
//! never becomes the active model.

use firmware_sim::plant::by_name;
use firmware_sim::vmcu::{Loopback, VirtualMcu, erased_flash};
use pacoh_core::device::presets::Preset;
use pacoh_core::link::client::Link;
use pacoh_core::{Activation, Arch, ImageContents, NormStats, Target};

fn image(arch: &Arch) -> Vec<u8> {
    let w: Vec<f32> = (0..usize::from(arch.particles) * arch.params_per_particle())
        .map(|i| ((i * 31 % 97) as f32 - 48.0) / 1000.0)
        .collect();
    let norm = NormStats::identity(arch.input_dim.into(), arch.output_dim.into());
    let c = ImageContents {
        arch,
        norm: &norm,
        weights: &w,
        aleatoric_std: None,
        actor: None,
        grbal: None,
        quant: None,
        target: None,
    };
    let mut buf = vec![0u8; c.encoded_len().unwrap()];
    let n = c.encode(&mut buf).unwrap();
    buf.truncate(n);
    buf
}

/// Flashes `img` into a fresh virtual MCU of `plant` built for `arch` (`new` when `None`); the active image's
/// CRC afterwards, or the refusal.
fn flash(plant: &str, arch: Option<Option<Arch>>, img: &[u8]) -> Result<Option<u32>, String> {
    let p = by_name(plant, None).unwrap();
    let mcu = match arch {
        None => VirtualMcu::new(p, erased_flash()),
        Some(a) => VirtualMcu::with_arch(p, erased_flash(), a),
    };
    let mut link = Link::new(Loopback::new(mcu), 1);
    let r = link.flash(img, |_, _| {}).map_err(|e| e.to_string());
    let active = link
        .stream_mut()
        .mcu
        .device()
        .active_image()
        .map(|i| i.crc());
    r.map(|_| active)
}

#[test]
fn the_car_accepts_its_firmwares_architecture_only() {
    let car = |name: &str, act| Preset::by_name(name).unwrap().arch(act);
    let ok = image(&car("car-2x32", Activation::Relu));
    assert!(flash("car", None, &ok).unwrap().is_some());
    for other in [
        car("car-2x64", Activation::Relu),
        car("car-2x32", Activation::Tanh),
    ] {
        let e = flash("car", None, &image(&other)).unwrap_err();
        assert!(e.contains("arch-mismatch"), "{e}");
        // A virtual MCU built for it takes it, as that firmware build would.
        assert!(
            flash("car", Some(Some(other)), &image(&other))
                .unwrap()
                .is_some()
        );
    }
    // A model of other dimensions (a sinusoid posterior: 1 → 1) is refused even by an any-architecture build.
    let sine = Arch {
        input_dim: 1,
        output_dim: 1,
        width: 8,
        depth: 2,
        activation: Activation::Tanh,
        particles: 4,
        target: Target::Absolute,
    };
    for arch in [None, Some(None)] {
        let e = flash("car", arch, &image(&sine)).unwrap_err();
        assert!(e.contains("arch-mismatch"), "{e}");
        let e = flash("pendulum", arch, &image(&sine)).unwrap_err();
        assert!(e.contains("arch-mismatch"), "{e}");
    }
    let pendulum = Arch {
        input_dim: 4,
        output_dim: 3,
        ..sine
    };
    assert!(
        flash("pendulum", None, &image(&pendulum))
            .unwrap()
            .is_some()
    );
}
