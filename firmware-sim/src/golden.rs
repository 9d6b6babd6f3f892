//! Host-side golden values: what the firmware must print for an image, computed by the x86 build of the
//! very same `pacoh-core` code.

use anyhow::{Result, bail};
use pacoh_core::ModelImage;
use pacoh_core::device::presets::{CarInput, act_car, predict_car};
use pacoh_core::device::probe::{Report, probe_input};

/// The reports a firmware must print for `image`'s probes `0..n`.
pub fn expected_reports(image: &ModelImage<'_>, n: u32) -> Result<Vec<Report>> {
    (0..n)
        .map(|k| {
            let mut x: CarInput = [0.0; 8];
            probe_input(k, &mut x);
            Ok(Report::from((k, &predict_car(image, &x)?)))
        })
        .collect()
}

/// Checks that `got` equals the x86 predictions for the same probes, bit for bit; the error names the
/// first differing probe and value.
pub fn compare(image: &ModelImage<'_>, got: &[Report]) -> Result<()> {
    if got.is_empty() {
        bail!("the firmware reported no predictions");
    }
    let want = expected_reports(image, got.len() as u32)?;
    for (g, w) in got.iter().zip(&want) {
        if g != w {
            bail!("probe {}: firmware printed {g:?}, x86 computes {w:?}", w.k);
        }
    }
    Ok(())
}

/// The car actor's actions the firmware must print for `image`'s probe observations `0..n` (the first six
/// values of each probe input), as bit patterns.
pub fn expected_actions(image: &ModelImage<'_>, n: u32) -> Result<Vec<[u32; 2]>> {
    (0..n)
        .map(|k| {
            let mut x: CarInput = [0.0; 8];
            probe_input(k, &mut x);
            let mut obs = [0.0f32; 6];
            obs.copy_from_slice(&x[..6]);
            Ok(act_car(image, &obs)?.map(f32::to_bits))
        })
        .collect()
}

/// Checks that the firmware's actor actions equal the x86 ones bit for bit.
pub fn compare_actions(image: &ModelImage<'_>, got: &[[u32; 2]]) -> Result<()> {
    if got.len() != crate::qemu::PROBES {
        bail!(
            "the firmware reported {} actor actions, not one per probe ({})",
            got.len(),
            crate::qemu::PROBES
        );
    }
    let want = expected_actions(image, got.len() as u32)?;
    for (k, (g, w)) in got.iter().zip(&want).enumerate() {
        if g != w {
            bail!("probe {k}: the firmware's actor gave {g:08x?}, x86 computes {w:08x?}");
        }
    }
    Ok(())
}

/// Checks the firmware's `PLAN` lines: one per [`pacoh_core::device::presets::TIMED_PLANS`] entry, with its sizes,
/// and the planned action and number of forwards of the x86 build bit for bit.
pub fn compare_plans(image: &ModelImage<'_>, got: &[crate::qemu::PlanBench]) -> Result<()> {
    let configs = pacoh_core::device::presets::TIMED_PLANS;
    if got.len() != configs.len() {
        bail!(
            "the firmware timed {} planner configurations, not {}",
            got.len(),
            configs.len()
        );
    }
    let mut storage = vec![0.0f32; pacoh_core::device::presets::COMPACT_PLAN_STORAGE];
    let state = &pacoh_core::device::presets::PLAN_PROBE_STATE;
    for (g, c) in got.iter().zip(configs) {
        let sizes = [
            c.population,
            c.horizon,
            c.iterations,
            c.elites,
            pacoh_core::device::presets::CAR_PLAN_DIM,
        ]
        .map(|v| v as u64);
        if [g.population, g.horizon, g.iterations, g.elites, g.dim] != sizes {
            bail!("the firmware timed {g:?}, expected the configuration {c:?}");
        }
        let host = match image.arch().width {
            32 => pacoh_core::device::presets::car_plan_step(
                c,
                &pacoh_core::device::presets::Car2x32::from_image(image)?,
                state,
                &mut storage,
            ),
            _ => pacoh_core::device::presets::car_plan_step(
                c,
                &pacoh_core::device::presets::Car2x64::from_image(image)?,
                state,
                &mut storage,
            ),
        };
        let Some((action, forwards)) = host else {
            bail!("the host could not plan with {c:?}");
        };
        if action.map(f32::to_bits) != g.action || u64::from(forwards) != g.forwards {
            bail!(
                "population {} horizon {}: the device planned {:08x?} with {} forwards, the host {:08x?} with {forwards}",
                c.population,
                c.horizon,
                g.action,
                g.forwards,
                action.map(f32::to_bits)
            );
        }
    }
    Ok(())
}

/// Decodes report bits back to numbers, for display.
pub fn bits_to_f32(bits: &[u32]) -> Vec<f32> {
    bits.iter().map(|b| f32::from_bits(*b)).collect()
}
