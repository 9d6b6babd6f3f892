//! Host-side golden values: what the firmware must print for an image, computed by the x86 build of the
//! very same `pacoh-core` code.

use anyhow::{Result, bail};
use pacoh_core::ModelImage;
use pacoh_core::control::planning::Block;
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
/// and the planned action and number of forwards of the x86 build bit for bit (the host planning one input
/// at a time, whatever block the firmware used); then its `BPLAN` lines (`block_plans`), the compact
/// configuration in other blocks, the same way.
pub fn compare_plans(
    image: &ModelImage<'_>,
    got: &[crate::qemu::PlanBench],
    block_plans: &[crate::qemu::PlanBench],
) -> Result<()> {
    let configs = pacoh_core::device::presets::TIMED_PLANS;
    if got.len() != configs.len() {
        bail!(
            "the firmware timed {} planner configurations, not {}",
            got.len(),
            configs.len()
        );
    }
    let mut storage = vec![0.0f32; pacoh_core::device::presets::COMPACT_PLAN_STORAGE];
    let compact = pacoh_core::device::presets::COMPACT_PLAN;
    let pairs = got
        .iter()
        .zip(configs)
        .chain(block_plans.iter().map(|g| (g, compact)));
    for (g, c) in pairs {
        compare_plan(image, g, c, &mut storage)?;
    }
    Ok(())
}

/// One timed control step `g` against the x86 build's with configuration `c`.
fn compare_plan(
    image: &ModelImage<'_>,
    g: &crate::qemu::PlanBench,
    c: pacoh_core::control::icem::IcemConfig,
    storage: &mut [f32],
) -> Result<()> {
    let state = &pacoh_core::device::presets::PLAN_PROBE_STATE;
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
            Block::One,
            &pacoh_core::device::presets::Car2x32::from_image(image)?,
            state,
            storage,
        ),
        _ => pacoh_core::device::presets::car_plan_step(
            c,
            Block::One,
            &pacoh_core::device::presets::Car2x64::from_image(image)?,
            state,
            storage,
        ),
    };
    let Some((action, forwards)) = host else {
        bail!("the host could not plan with {c:?}");
    };
    if action.map(f32::to_bits) != g.action || u64::from(forwards) != g.forwards {
        bail!(
            "population {} horizon {} block {}: the device planned {:08x?} with {} forwards, the host {:08x?} with {forwards}",
            c.population,
            c.horizon,
            g.block,
            g.action,
            g.forwards,
            action.map(f32::to_bits)
        );
    }
    Ok(())
}

/// What the x86 build computes for a GrBAL image on the firmware's probe window (the first
/// `min(M, window)` probe transitions): the adaptation alone, then one control step per
/// [`pacoh_core::device::presets::TIMED_PLANS`] entry.
pub fn expected_grbal(
    image: &ModelImage<'_>,
    window: usize,
) -> Result<(u32, usize, Vec<pacoh_core::device::grbal::GrbalStep>)> {
    use pacoh_core::device::grbal::{grbal_plan_step, grbal_storage_len, probe_transition};
    use pacoh_core::device::presets::{COMPACT_PLAN_STORAGE, PLAN_PROBE_STATE, TIMED_PLANS};
    let records: Vec<_> = (0..window as u32).map(probe_transition).collect();
    let recent = pacoh_core::link::log::Recent::new(&records, &[]);
    let width = usize::from(image.arch().width);
    let mut storage = vec![0.0f32; grbal_storage_len(width, window)];
    let mut plan = vec![0.0f32; COMPACT_PLAN_STORAGE];
    let step = |c, storage: &mut [f32], plan: &mut [f32]| match width {
        32 => grbal_plan_step::<32>(c, image, recent, &PLAN_PROBE_STATE, storage, plan),
        64 => grbal_plan_step::<64>(c, image, recent, &PLAN_PROBE_STATE, storage, plan),
        _ => None,
    };
    let steps = TIMED_PLANS
        .into_iter()
        .map(|c| step(c, &mut storage, &mut plan))
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| anyhow::anyhow!("the host could not adapt and plan on this GrBAL image"))?;
    let first = steps
        .first()
        .ok_or_else(|| anyhow::anyhow!("no planner configurations"))?;
    Ok((first.weights_crc, first.points, steps))
}

/// Checks the firmware's `GRBAL` and `GPLAN` lines against the x86 build bit for bit: the adapted weights'
/// CRC, the window's points, and every planned action and forward count.
pub fn compare_grbal(
    image: &ModelImage<'_>,
    window: usize,
    adapt: &crate::qemu::GrbalBench,
    plans: &[(crate::qemu::PlanBench, crate::qemu::GrbalBench)],
) -> Result<()> {
    let (crc, points, steps) = expected_grbal(image, window)?;
    if (adapt.crc, adapt.points) != (crc, points as u64) {
        bail!(
            "the device adapted on {} points to weights of CRC {:08x}, the host on {points} to {crc:08x}",
            adapt.points,
            adapt.crc
        );
    }
    if plans.len() != steps.len() {
        bail!(
            "the firmware timed {} GrBAL steps, not {}",
            plans.len(),
            steps.len()
        );
    }
    for ((p, g), s) in plans.iter().zip(&steps) {
        let host = (
            s.action.map(f32::to_bits),
            u64::from(s.forwards),
            s.weights_crc,
        );
        if (p.action, p.forwards, g.crc) != host {
            bail!(
                "population {} horizon {}: the device planned {:08x?} ({} forwards, θ' {:08x}), the host {:08x?} ({} forwards, θ' {:08x})",
                p.population,
                p.horizon,
                p.action,
                p.forwards,
                g.crc,
                host.0,
                host.1,
                host.2
            );
        }
    }
    Ok(())
}

/// Decodes report bits back to numbers, for display.
pub fn bits_to_f32(bits: &[u32]) -> Vec<f32> {
    bits.iter().map(|b| f32::from_bits(*b)).collect()
}
