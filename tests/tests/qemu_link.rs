//! QEMU in the loop: the Cortex-M firmware serves the serial protocol on its UART0; the car's plant runs on
//! the host and each control step is a `ControlStep` exchange. The episode must equal, bit for bit, the same
//! episode on the in-process virtual MCU; and the firmware must take a flash over the link.
//!
//! Needs `qemu-system-arm` and the `thumbv7em-none-eabihf` target (the README's test command installs both).

use firmware_sim::hil::{episode_on_vmcu, episode_over_link, spawn_qemu_link};
use firmware_sim::plant::by_name;
use firmware_sim::qemu::build_link_firmware;
use pacoh_core::device::presets::{McuTarget, Preset};
use pacoh_core::link::client::Link;
use pacoh_core::link::protocol::PolicyKind;

#[test]
fn an_episode_through_qemu_equals_the_virtual_mcu() {
    let preset = Preset::by_name("car-2x32").unwrap();
    let elf = build_link_firmware(preset).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let q = spawn_qemu_link(&elf, &dir.path().join("uart0.sock")).unwrap();
    let mut link = Link::new(q.stream.try_clone().unwrap(), 1);
    link.timeout = std::time::Duration::from_secs(2);

    let st = link.status().unwrap();
    assert_eq!((st.obs_dim, st.action_dim), (6, 2));
    assert_eq!(st.active_slot, None);

    let policy = PolicyKind::Random {
        beta: 2.0,
        scale: 0.5,
    };
    let setting = "slick-slick-200g-fast";
    let mut plant = by_name("car", Some(setting)).unwrap();
    let got = episode_over_link(&mut link, plant.as_mut(), policy, 42, 40).unwrap();
    let want = episode_on_vmcu(by_name("car", Some(setting)).unwrap(), policy, 42, 40).unwrap();
    assert!(got.steps.len() > 10, "{} steps", got.steps.len());
    assert_eq!(got.steps.len(), want.steps.len());
    assert!(got.steps.iter().any(|(_, a)| a.iter().any(|&v| v != 0.0)));
    for (i, (g, w)) in got.steps.iter().zip(&want.steps).enumerate() {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&g.0), bits(&w.0), "observation of step {i}");
        assert_eq!(bits(&g.1), bits(&w.1), "action of step {i}");
    }
    assert_eq!(got, want);

    // The firmware logged the episode: pull it over the UART.
    let pulled = link.pull_logs(0).unwrap();
    assert_eq!(pulled.records.len(), got.steps.len());
    assert!(pulled.records.last().unwrap().done);
    assert_eq!(pulled.missing, 0);

    // Flash a car image over the UART into the firmware's slot, and activate it.
    let img = pacoh_learn::formats::images::random_image(
        &preset.arch(pacoh_core::Activation::Relu),
        3,
        None,
    )
    .unwrap();
    link.flash(&img, |_, _| {}).unwrap();
    let st = link.status().unwrap();
    assert_eq!(st.active_slot, Some(0));
    assert_eq!(st.slots[0].len as usize, img.len());
    // An image of another architecture that fits the slot (tanh; the firmware is built for ReLU) is refused
    // by the firmware itself at commit, and the active image stays.
    let other = pacoh_learn::formats::images::random_image(
        &preset.arch(pacoh_core::Activation::Tanh),
        3,
        None,
    )
    .unwrap();
    match link.flash(&other, |_, _| {}) {
        Err(pacoh_core::link::client::LinkError::Refused(
            pacoh_core::link::protocol::Refusal::ImageRejected { code },
        )) => assert_eq!(code.as_str(), "arch-mismatch"),
        r => panic!("expected an arch-mismatch refusal, got {r:?}"),
    }
    assert_eq!(link.status().unwrap().active_slot, Some(0));
}

/// Flashes `img` into the serial-link firmware in QEMU and into the virtual MCU, runs a `PolicyKind::Model`
/// episode of `steps` steps on both, and checks that observations and actions are the same bits.
fn model_episode_equals_the_virtual_mcu(img: &[u8], steps: u32) -> Vec<(Vec<f32>, Vec<f32>)> {
    model_episode_on(McuTarget::CortexM4F, img, steps)
}

/// [`model_episode_equals_the_virtual_mcu`] with the serial-link firmware of `target`, planning with its
/// `device_plan`.
fn model_episode_on(target: McuTarget, img: &[u8], steps: u32) -> Vec<(Vec<f32>, Vec<f32>)> {
    use firmware_sim::vmcu::{Loopback, VirtualMcu, erased_flash};
    use pacoh_core::link::protocol::{Request, Response};
    let preset = Preset::by_name("car-2x32").unwrap();
    let policy = PolicyKind::Model { beta: 0.25 };
    let (setting, seed) = ("grippy-grippy-0g-fast", 9u64);

    let elf = firmware_sim::qemu::build_link_firmware_for(target, preset).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let q = firmware_sim::hil::spawn_qemu_link_on(target, &elf, &dir.path().join("uart0.sock"))
        .unwrap();
    let mut link = Link::new(q.stream.try_clone().unwrap(), 1);
    link.timeout = std::time::Duration::from_secs(20);
    link.flash(img, |_, _| {}).unwrap();
    let mut plant = by_name("car", Some(setting)).unwrap();
    let got = episode_over_link(&mut link, plant.as_mut(), policy, seed, steps).unwrap();
    // The control loop's stack high-water mark (reported after the frame that raised it) within its budget.
    let t0 = std::time::Instant::now();
    while q.stack().is_none_or(|m| m.used < 60_000) && t0.elapsed().as_secs() < 5 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let mark = q.stack().expect("the firmware reported its stack");
    eprintln!(
        "serial-link firmware stack: {} of {} bytes",
        mark.used, mark.size
    );
    assert!(
        mark.used > 60_000 && mark.used <= firmware_sim::qemu::LINK_STACK_BUDGET,
        "{mark:?}"
    );

    let mcu = VirtualMcu::new(by_name("car", Some(setting)).unwrap(), erased_flash())
        .with_planner(target.device_plan())
        .unwrap();
    let mut lb = Link::new(Loopback::new(mcu), 1);
    lb.flash(img, |_, _| {}).unwrap();
    lb.stream_mut().mcu.trace = Some(Vec::new());
    let r = lb
        .request(&Request::StartEpisode {
            policy,
            seed,
            max_steps: steps,
        })
        .unwrap();
    assert_eq!(r, Response::Ack);
    let want = lb.stream_mut().mcu.trace.take().unwrap();
    assert_eq!(got.steps.len(), steps as usize);
    assert_eq!(got.steps, want);
    assert!(got.steps.iter().any(|(_, a)| a.iter().any(|&v| v != 0.0)));
    got.steps
        .iter()
        .map(|(o, a)| (o.to_vec(), a.to_vec()))
        .collect()
}

#[test]
fn a_planned_episode_on_the_cortex_m7_equals_the_virtual_mcu() {
    // The Cortex-M7 build plans with its own preset (`DEVICE_PLAN_M7`: population 24, horizon 10, 2
    // iterations) over the same UART protocol, bit for bit with the virtual MCU planning with it.
    let preset = Preset::by_name("car-2x32").unwrap();
    let img = pacoh_learn::formats::images::random_image(
        &preset.arch(pacoh_core::Activation::Relu),
        5,
        None,
    )
    .unwrap();
    assert_ne!(
        McuTarget::CortexM7.device_plan(),
        McuTarget::CortexM4F.device_plan()
    );
    model_episode_on(McuTarget::CortexM7, &img, 6);
}

#[test]
fn a_planned_episode_on_the_cortex_m_equals_the_virtual_mcu() {
    // The firmware's 30 Hz iCEM (`DEVICE_PLAN`: population 8, horizon 8, 1 iteration) planning on a flashed car image,
    // in QEMU and on the virtual MCU: the same observations and actions, bit for bit.
    let preset = Preset::by_name("car-2x32").unwrap();
    let img = pacoh_learn::formats::images::random_image(
        &preset.arch(pacoh_core::Activation::Relu),
        5,
        None,
    )
    .unwrap();
    model_episode_equals_the_virtual_mcu(&img, 4);
}

#[test]
fn a_sac_actor_episode_on_the_cortex_m_equals_the_virtual_mcu() {
    // A SAC policy trained on the host (briefly, on the true car), exported with a car ensemble into an
    // image (format version 2), flashed over the UART: the firmware runs the 2×64 actor instead of
    // planning, in QEMU as on the virtual MCU, bit for bit.
    use pacoh_learn::policy::sac::{EnvSpec, SacConfig};
    let preset = Preset::by_name("car-2x32").unwrap();
    let base = pacoh_learn::formats::images::random_image(
        &preset.arch(pacoh_core::Activation::Relu),
        6,
        None,
    )
    .unwrap();
    let post = pacoh_learn::formats::export::posterior_from_image(
        &pacoh_core::ModelImage::parse(&base).unwrap(),
    );
    let mut plant = by_name("car", Some("grippy-grippy-0g-fast")).unwrap();
    let starts: Vec<Vec<f32>> = (0..4)
        .map(|s| {
            plant.reset(s);
            plant.observe().iter().map(|&v| v as f32).collect()
        })
        .collect();
    let env = EnvSpec::unit_actions(plant.reward_task(), vec![0.0; 6], vec![1.0; 6]);
    let cfg = SacConfig {
        actor_hidden: vec![64, 64],
        critic_hidden: vec![32, 32],
        gradient_steps: 100,
        batch_size: 32,
        learning_starts: 64,
        rollouts: 8,
        rollout_len: 8,
        ..SacConfig::default()
    };
    let policy = pacoh_learn::policy::sac::train(
        &pacoh_experiment::plants::true_plant(plant.as_ref()),
        &env,
        &starts,
        &cfg,
        1,
        |_| {},
    )
    .unwrap()
    .renormalized(&post.norm.input_mean[..6], &post.norm.input_std[..6])
    .unwrap();
    let (shape, params) = policy.deploy_network();
    let img = pacoh_learn::formats::export::image_with_actor(
        &post,
        Some(pacoh_learn::formats::export::ActorExport {
            shape: &shape,
            params: &params,
            low: &policy.low,
            high: &policy.high,
        }),
    )
    .unwrap();
    let steps = model_episode_equals_the_virtual_mcu(&img, 40);
    // and every action is the actor's (not a plan)
    let image = pacoh_core::ModelImage::parse(&img).unwrap();
    for (obs, action) in steps {
        let obs: [f32; 6] = obs.try_into().unwrap();
        let want = pacoh_core::device::presets::act_car(&image, &obs).unwrap();
        assert_eq!(action, want.to_vec());
        // and what the host policy computes, up to rounding
        for (h, c) in policy.act(&obs).iter().zip(want) {
            assert!((h - c).abs() < 1e-5, "host {h} vs car {c}");
        }
    }
}

/// The first seven columns of `episodes.csv` (agent, seed, task, episode, return, …) of a toy `pacoh experiment`
/// on the car with `agents` (and `extra` flags), planned with the firmware's `DEVICE_PLAN`, in `venue`
/// (`--planner device` or `--via-qemu`).
fn device_plan_episodes(
    dir: &std::path::Path,
    agents: &str,
    extra: &[&str],
    venue: &str,
) -> Vec<String> {
    use clap::Parser;
    let cfg = pacoh_experiment::ExperimentConfig {
        planner: pacoh_core::device::presets::DEVICE_PLAN,
        ..Default::default()
    };
    let toml = dir.join("device-plan.toml");
    std::fs::write(&toml, cfg.to_toml()).unwrap();
    let name = format!("{venue}{}", extra.concat());
    let out = dir.join(name.trim_start_matches('-').replace(' ', "-"));
    let mut args = vec!["pacoh", "experiment", "--config", toml.to_str().unwrap()];
    args.extend(["--env", "car", "--agents", agents, "--seeds", "1"]);
    args.extend([
        "--train-tasks",
        "2",
        "--meta-episodes",
        "1",
        "--test-tasks",
        "1",
    ]);
    args.extend([
        "--episodes",
        "2",
        "--meta-iterations",
        "20",
        "--adapt-iterations",
        "20",
    ]);
    args.extend_from_slice(extra);
    args.extend(venue.split(' '));
    args.extend(["--out", out.to_str().unwrap()]);
    pacoh_host::cli::run(pacoh_host::cli::Cli::try_parse_from(args).unwrap()).unwrap();
    let text = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
    text.lines()
        .map(|l| l.split(',').take(7).collect::<Vec<_>>().join(","))
        .collect::<Vec<_>>()
}

/// `pacoh experiment --via-qemu`: the car's episodes on the Cortex-M4F firmware in QEMU give the returns of
/// the car's planner in process (`--planner device`) when the experiment plans with the firmware's
/// `DEVICE_PLAN`: the same firmware logic, the same bits.
#[test]
fn experiment_episodes_in_qemu_equal_the_cars_planner_in_process() {
    let dir = tempfile::tempdir().unwrap();
    let run = |venue| device_plan_episodes(dir.path(), "pacoh-rl,hucrl", &[], venue);
    let device = run("--planner device");
    let qemu = run("--via-qemu");
    assert_eq!(device.len(), 1 + 2 * 2);
    assert_eq!(qemu, device);
}

/// `pacoh experiment --integer --via-qemu`: the firmware plans on the images' 16-bit integer copies with
/// SMLAD and gives the returns of the car's planner in process on the same copies (portable integer code):
/// the same bits; and the integer path is not the f32 one.
#[test]
fn integer_episodes_in_qemu_equal_the_cars_planner_in_process() {
    let dir = tempfile::tempdir().unwrap();
    let run =
        |extra: &[&str], venue| device_plan_episodes(dir.path(), "pacoh-rl,hucrl", extra, venue);
    let device = run(&["--integer"], "--planner device");
    let qemu = run(&["--integer"], "--via-qemu");
    assert_eq!(device.len(), 1 + 2 * 2);
    assert_eq!(qemu, device);
    assert_ne!(run(&[], "--planner device"), device);
}

/// `pacoh experiment --agents grbal --via-qemu`: the firmware adapts the GrBAL image's network on the
/// episode's transitions from its log ring before every step and plans on it, as the car's planner in process
/// adapts on the same records: the same returns.
#[test]
fn grbal_episodes_in_qemu_equal_the_cars_planner_in_process() {
    let dir = tempfile::tempdir().unwrap();
    let extra = ["--grbal-iterations", "30"];
    let run = |venue| device_plan_episodes(dir.path(), "grbal", &extra, venue);
    let device = run("--planner device");
    let qemu = run("--via-qemu");
    assert_eq!(device.len(), 1 + 2);
    assert!(
        device.iter().skip(1).all(|l| l.starts_with("grbal,")),
        "{device:?}"
    );
    assert_eq!(qemu, device);
}

/// The serial-link firmware adapts GrBAL images on windows up to the memory it reserves for them
/// (`presets::SERIAL_LINK_GRBAL_WINDOW`): an image with that window plans in QEMU as on the virtual MCU, bit
/// for bit, and one with a longer window is refused when it is flashed, with its code, and never activated.
#[test]
fn the_firmware_plans_grbal_windows_up_to_its_memory_and_refuses_longer_ones_at_flash() {
    use pacoh_core::device::firmware::GRBAL_WINDOW_CODE;
    use pacoh_core::device::presets::SERIAL_LINK_GRBAL_WINDOW as WINDOW;
    use pacoh_core::link::client::LinkError;
    use pacoh_core::link::protocol::Refusal;
    let arch = Preset::by_name("car-2x32")
        .unwrap()
        .arch(pacoh_core::Activation::Relu);
    let image =
        |window| pacoh_learn::formats::images::random_grbal_image(&arch, 3, 0.003, window).unwrap();
    // longer than the window, so that the last steps adapt on a full one
    model_episode_equals_the_virtual_mcu(&image(WINDOW), WINDOW as u32 + 6);

    let elf = build_link_firmware(Preset::by_name("car-2x32").unwrap()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let q = spawn_qemu_link(&elf, &dir.path().join("uart0.sock")).unwrap();
    let mut link = Link::new(q.stream.try_clone().unwrap(), 1);
    link.timeout = std::time::Duration::from_secs(20);
    match link.flash(&image(WINDOW + 1), |_, _| {}) {
        Err(LinkError::Refused(Refusal::ImageRejected { code })) => {
            assert_eq!(code.as_str(), GRBAL_WINDOW_CODE)
        }
        r => panic!("a window longer than the firmware's memory was not refused: {r:?}"),
    }
    assert_eq!(link.status().unwrap().active_slot, None);
}
