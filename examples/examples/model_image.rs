//! Builds a model image for the car's ensemble, parses and inspects it, and predicts with it.
//!
//! The image holds an untrained ensemble (random Glorot weights, so the particles disagree) with the
//! firmware preset `car-2x32`: state (x, y, θ, v_x, v_y, ω) and action (steering, throttle) in, the change of
//! the state out, 9 particles of two hidden layers of 32 units. A trained image (`pacoh build-image`) is
//! read and run the same way.
//!
//! Run it with `cargo run --release -p pacoh-examples --example model_image`.

use pacoh_core::device::presets::Car2x32;
use pacoh_core::{Activation, EnsembleScratch, ModelImage, Prediction, Target};
use pacoh_learn::formats::images;

fn main() -> anyhow::Result<()> {
    // The architecture of the firmware's car-2x32 ensemble, and an image of it (bytes, as flashed).
    let arch = Car2x32::arch(Activation::Relu, Target::Delta);
    let bytes = images::random_image(&arch, 7, None)?;

    // Parsing checks the header, the sizes and the CRC-32C; the image borrows `bytes`.
    let image = ModelImage::parse(&bytes)?;
    let a = image.arch();
    println!(
        "image: {} bytes, format version {}, CRC-32C {:#010x}",
        image.total_len(),
        image.version(),
        image.crc()
    );
    println!("architecture: {a}");
    println!(
        "parameters: {} per particle, {} in all; {} MACs per ensemble forward",
        a.params_per_particle(),
        a.params_per_particle() * usize::from(a.particles),
        a.macs_per_particle() * usize::from(a.particles)
    );

    // Input (x, y, θ, v_x, v_y, ω, steering, throttle), run by the core's ensemble (the firmware's code).
    let input = [0.0, 0.0, 0.1, 1.0, 0.0, 0.2, 0.3, 0.5];
    let car = Car2x32::from_image(&image)?;
    let mut out = Prediction::default();
    car.predict(&input, &mut EnsembleScratch::new(), &mut out);
    println!("next-state mean: {:.4?}", out.mean);
    println!("epistemic std:   {:.4?}", out.epistemic_std);

    // The host's helper runs any image and agrees with the core.
    let host = images::predict(&image, &input)?;
    assert_eq!(a, &arch);
    assert_eq!(host.mean, out.mean);
    assert!(out.epistemic_std.iter().all(|&s| s > 0.0 && s.is_finite()));
    Ok(())
}

/// `cargo test` runs the example: its assertions are the test.
#[test]
fn runs() {
    main().unwrap();
}
