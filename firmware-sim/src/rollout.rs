//! Stepping a plant from outside: a given initial state and an action sequence → the state trajectory.
//!
//! This is the open-loop check of a plant model (`firmware-sim rollout --plant car --actions a.csv`): the
//! physics alone, no controller.
//!
//! - [`rollout`] starts a new episode at the given state ([`Plant::set_state`]), applies the actions one per
//!   control period and records, after each, the state, the observation, the action as applied (clipped to
//!   [−1, 1]), the reward and whether the episode ended. It **stops at the end of the episode** (goal reached,
//!   out of bounds, or the plant's step limit), because the plant's episode semantics (the car's goal bonus,
//!   the step counter) end there; [`Trajectory::unused_actions`] says how many actions were left over.
//! - Observations are noise-free unless a noise seed is given; then they are drawn from the plant's
//!   observation-noise stream seeded with it. The states are always the true ones.
//! - [`read_actions_csv`] reads the actions: a **required header** naming the columns, either the plant's
//!   action names (`steering,throttle` for the car, `torque`, `force`) or `a0,a1,...`, then one row per
//!   step. Blank lines and lines starting with `#` are skipped. Every error names the file, the line and the
//!   problem (wrong number of columns, not a number, not finite, outside [−1, 1]). Out-of-range values are
//!   rejected rather than clipped, because a value of, say, 2 usually means someone wrote a torque in N m
//!   where a normalised action belongs.
//! - [`write_csv`] writes one row per step: `step,t,<state>,obs_<observation>,<action>,reward,done`, where
//!   `step` counts from 1, `t = step·dt` is the time at which the state is reached, the action is the one
//!   applied during the preceding period, and `done` is 0 or 1. The observation columns (beyond the issue's
//!   `step,t,<state>,<action>,reward,done`) make a `--noise-seed` visible; they are always present, so the
//!   columns do not depend on the options. Numbers are written in Rust's shortest round-trip form.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};

use crate::plant::{self, PLANTS, Plant};

/// A rolled-out trajectory: one entry per applied action.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    /// The plant's name.
    pub plant: String,
    /// The plant's task.
    pub task: String,
    /// Control period (s).
    pub dt: f64,
    /// Names of the state components.
    pub state_names: &'static [&'static str],
    /// Names of the observation components.
    pub obs_names: &'static [&'static str],
    /// Names of the action components.
    pub action_names: &'static [&'static str],
    /// The initial state.
    pub init: Vec<f64>,
    /// The state after each action.
    pub states: Vec<Vec<f64>>,
    /// The observation after each action (noisy when a noise seed was given).
    pub observations: Vec<Vec<f64>>,
    /// The actions as applied (clipped to [−1, 1]).
    pub actions: Vec<Vec<f64>>,
    /// The reward of each transition.
    pub rewards: Vec<f64>,
    /// The episode ended at the last step.
    pub done: bool,
    /// Actions not applied because the episode had ended.
    pub unused_actions: usize,
}

impl Trajectory {
    /// Number of steps taken.
    pub fn len(&self) -> usize {
        self.states.len()
    }

    /// No step was taken.
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// Sum of the rewards.
    pub fn total_reward(&self) -> f64 {
        self.rewards.iter().sum()
    }
}

/// Rolls `plant` out from `init` under `actions` (see the module docs); `noise`: seed of the observation
/// noise, `None` for noise-free observations. Errors on a bad initial state or an action of the wrong length.
pub fn rollout(
    plant: &mut dyn Plant,
    init: &[f64],
    actions: &[Vec<f64>],
    noise: Option<u64>,
) -> Result<Trajectory> {
    let dim = plant.action_dim();
    if let Some((k, a)) = actions.iter().enumerate().find(|(_, a)| a.len() != dim) {
        bail!(
            "action {} has {} components; {} takes {dim} ({})",
            k + 1,
            a.len(),
            plant.name(),
            plant.action_names().join(",")
        );
    }
    plant
        .set_state(init)
        .with_context(|| format!("bad initial state for {}", plant.name()))?;
    if let Some(seed) = noise {
        plant.seed_noise(seed);
    }
    let mut t = Trajectory {
        plant: plant.name().to_string(),
        task: plant.task(),
        dt: plant.dt(),
        state_names: plant.state_names(),
        obs_names: plant.obs_names(),
        action_names: plant.action_names(),
        init: init.to_vec(),
        states: Vec::with_capacity(actions.len()),
        observations: Vec::with_capacity(actions.len()),
        actions: Vec::with_capacity(actions.len()),
        rewards: Vec::with_capacity(actions.len()),
        done: false,
        unused_actions: 0,
    };
    for (k, a) in actions.iter().enumerate() {
        let step = plant.step(a);
        if let Some(why) = plant.fault() {
            // The step did not happen: the trajectory ends before it.
            eprintln!("warning: {why}; the {k} steps before it are written");
            t.done = true;
            t.unused_actions = actions.len() - k;
            break;
        }
        t.states.push(plant.state().to_vec());
        t.observations.push(if noise.is_some() {
            plant.observe_noisy()
        } else {
            plant.observe()
        });
        t.actions
            .push((0..dim).map(|i| plant::action_component(a, i)).collect());
        t.rewards.push(step.reward);
        if step.done {
            t.done = true;
            t.unused_actions = actions.len() - k - 1;
            break;
        }
    }
    Ok(t)
}

/// Parses an actions CSV (module docs) for a plant with action components `names`; `source` names the
/// input in error messages.
pub fn parse_actions_csv(text: &str, names: &[&str], source: &str) -> Result<Vec<Vec<f64>>> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let Some((hline, header)) = lines.next() else {
        bail!(
            "{source}: empty; expected a header ({}) and one row per step",
            names.join(",")
        );
    };
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let generic: Vec<String> = (0..names.len()).map(|i| format!("a{i}")).collect();
    let matches = |want: &[&str]| {
        cols.len() == want.len()
            && cols
                .iter()
                .zip(want)
                .all(|(c, w)| c.eq_ignore_ascii_case(w))
    };
    let generic_refs: Vec<&str> = generic.iter().map(String::as_str).collect();
    if !matches(names) && !matches(&generic_refs) {
        bail!(
            "{source} line {hline}: header '{header}' should be '{}' or '{}'",
            names.join(","),
            generic.join(",")
        );
    }
    let mut out = Vec::new();
    for (n, line) in lines {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        ensure!(
            fields.len() == names.len(),
            "{source} line {n}: expected {} values ({}), found {}",
            names.len(),
            names.join(","),
            fields.len()
        );
        let row = fields
            .iter()
            .zip(names)
            .map(|(f, name)| {
                let v: f64 = f.parse().map_err(|_| {
                    anyhow::anyhow!("{source} line {n}: {name} '{f}' is not a number")
                })?;
                ensure!(
                    v.is_finite(),
                    "{source} line {n}: {name} is {f}, not a finite number"
                );
                ensure!(
                    (-1.0..=1.0).contains(&v),
                    "{source} line {n}: {name} = {v} is outside [-1, 1] (actions are normalised)"
                );
                Ok(v)
            })
            .collect::<Result<Vec<f64>>>()?;
        out.push(row);
    }
    ensure!(!out.is_empty(), "{source}: no actions after the header");
    Ok(out)
}

/// Reads an actions CSV file for a plant with action components `names` ([`parse_actions_csv`]).
pub fn read_actions_csv(path: &Path, names: &[&str]) -> Result<Vec<Vec<f64>>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse_actions_csv(&text, names, &path.display().to_string())
}

/// Writes `traj` as CSV with a header (module docs).
pub fn write_csv(traj: &Trajectory, mut w: impl Write) -> Result<()> {
    let mut header = vec!["step".to_string(), "t".to_string()];
    header.extend(traj.state_names.iter().map(|s| s.to_string()));
    header.extend(traj.obs_names.iter().map(|s| format!("obs_{s}")));
    header.extend(traj.action_names.iter().map(|s| s.to_string()));
    header.extend(["reward".to_string(), "done".to_string()]);
    writeln!(w, "{}", header.join(","))?;
    let n = traj.len();
    for k in 0..n {
        let step = k + 1;
        let mut row = vec![step.to_string(), (step as f64 * traj.dt).to_string()];
        let vals = traj.states[k]
            .iter()
            .chain(&traj.observations[k])
            .chain(&traj.actions[k])
            .chain([&traj.rewards[k]]);
        row.extend(vals.map(f64::to_string));
        row.push(u8::from(traj.done && step == n).to_string());
        writeln!(w, "{}", row.join(","))?;
    }
    w.flush()?;
    Ok(())
}

/// Parses a comma-separated state for a plant with state components `names`.
pub fn parse_state(text: &str, names: &[&str]) -> Result<Vec<f64>> {
    let fields: Vec<&str> = text.split(',').map(str::trim).collect();
    ensure!(
        fields.len() == names.len(),
        "--init needs {} values ({}), got {}",
        names.len(),
        names.join(","),
        fields.len()
    );
    fields
        .iter()
        .zip(names)
        .map(|(f, name)| {
            let v: f64 = f
                .parse()
                .map_err(|_| anyhow::anyhow!("--init: {name} '{f}' is not a number"))?;
            ensure!(v.is_finite(), "--init: {name} is {f}, not a finite number");
            Ok(v)
        })
        .collect()
}

/// Options of the `rollout` command: step a plant open-loop through an action sequence.
#[derive(Clone, Debug, clap::Args)]
pub struct RolloutArgs {
    /// The plant to simulate.
    #[arg(long, value_parser = clap::builder::PossibleValuesParser::new(PLANTS))]
    pub plant: String,
    /// The plant's task (setting): `default`, `random-<seed>`, for the car a hardware-like
    /// `{grippy|slick}-{grippy|slick}-{0g|200g|400g}-{slow|fast}`, for the cart-pole `m<mass>-l<length>`.
    #[arg(long, default_value = "default")]
    pub task: String,
    /// Initial state, comma-separated in the plant's state order (car: x,y,theta,vx,vy,omega; pendulum:
    /// theta,omega; cart-pole: x,theta,x_dot,theta_dot). Default: the mean of the task's reset distribution.
    #[arg(long, value_name = "X,Y,...", allow_hyphen_values = true)]
    pub init: Option<String>,
    /// Actions, one row per control step, in [-1, 1], with a header naming the columns (the plant's action
    /// names, e.g. `steering,throttle`, or `a0,a1,...`).
    #[arg(long, value_name = "FILE.csv")]
    pub actions: PathBuf,
    /// Where to write the trajectory CSV (default: standard output).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Add the plant's observation noise, drawn from this seed (default: noise-free observations).
    #[arg(long, value_name = "N")]
    pub noise_seed: Option<u64>,
    /// Replace an existing trajectory file.
    #[arg(long)]
    pub force: bool,
}

/// Runs the `rollout` command: builds the plant, rolls it out and writes the CSV.
pub fn run(args: &RolloutArgs) -> Result<()> {
    if let Some(out) = &args.out {
        pacoh_core::files::OutputRule::new([&args.actions], args.force).file(out)?;
    }
    let mut p = plant::by_name(&args.plant, Some(&args.task))?;
    let init = match &args.init {
        Some(s) => parse_state(s, p.state_names())?,
        None => p.reset_mean(),
    };
    let actions = read_actions_csv(&args.actions, p.action_names())?;
    let traj = rollout(p.as_mut(), &init, &actions, args.noise_seed)?;
    match &args.out {
        Some(path) => pacoh_core::files::write_atomically_with(path, |w| {
            write_csv(&traj, w).map_err(std::io::Error::other)
        })?,
        None => {
            write_csv(&traj, std::io::stdout().lock()).context("cannot write to standard output")?
        }
    }
    if traj.unused_actions > 0 {
        eprintln!(
            "note: the episode ended after {} of {} actions; the remaining {} were not applied",
            traj.len(),
            actions.len(),
            traj.unused_actions
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const CAR: &[&str] = &["steering", "throttle"];

    fn err(text: &str) -> String {
        parse_actions_csv(text, CAR, "a.csv")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn parses_named_and_generic_headers() {
        let a = parse_actions_csv(
            "steering,throttle\n0.5,-1\n\n# comment\n 0 , 1 \n",
            CAR,
            "a.csv",
        )
        .unwrap();
        assert_eq!(a, vec![vec![0.5, -1.0], vec![0.0, 1.0]]);
        let a = parse_actions_csv("# actions\nA0,a1\r\n1e-1,0.25\r\n", CAR, "a.csv").unwrap();
        assert_eq!(a, vec![vec![0.1, 0.25]]);
    }

    #[test]
    fn csv_errors_name_the_line_and_the_problem() {
        assert!(err("").contains("empty"));
        assert!(err("throttle,steering\n0,0\n").contains("line 1: header 'throttle,steering'"));
        assert!(err("steering,throttle\n").contains("no actions"));
        let e = err("steering,throttle\n0,0\n0.1,0.2,0.3\n");
        assert!(
            e.contains("line 3") && e.contains("expected 2 values") && e.contains("found 3"),
            "{e}"
        );
        let e = err("steering,throttle\n0,abc\n");
        assert!(e.contains("line 2: throttle 'abc' is not a number"), "{e}");
        let e = err("a0,a1\n0,0\n\nNaN,0\n");
        assert!(
            e.contains("line 4: steering is NaN, not a finite number"),
            "{e}"
        );
        let e = err("a0,a1\ninf,0\n");
        assert!(e.contains("not a finite number"), "{e}");
        let e = err("a0,a1\n0,1.5\n");
        assert!(
            e.contains("line 2: throttle = 1.5 is outside [-1, 1]"),
            "{e}"
        );
        assert!(err("a0,a1\n0\n").contains("found 1"));
    }

    #[test]
    fn rollout_equals_stepping_by_hand() {
        let actions: Vec<Vec<f64>> = (0..25).map(|k| vec![(k as f64 * 0.4).sin(), 0.7]).collect();
        let init = [-1.0, -1.2, 1.4, 0.1, 0.0, 0.0];
        let mut p = plant::by_name("car", Some("slick-grippy-200g-fast")).unwrap();
        let traj = rollout(p.as_mut(), &init, &actions, None).unwrap();

        let mut q = plant::by_name("car", Some("slick-grippy-200g-fast")).unwrap();
        q.set_state(&init).unwrap();
        for (k, a) in actions.iter().enumerate() {
            let s = q.step(a);
            assert_eq!(traj.states[k], q.state());
            assert_eq!(traj.observations[k], q.observe());
            assert_eq!(traj.rewards[k], s.reward);
            assert_eq!(traj.actions[k], *a);
        }
        assert_eq!((traj.len(), traj.done, traj.unused_actions), (25, false, 0));
        assert_eq!(traj.init, init);
        assert_eq!(traj.total_reward(), traj.rewards.iter().sum::<f64>());
    }

    #[test]
    fn noise_only_with_a_seed_and_reproducible() {
        let actions = vec![vec![0.3, 0.5]; 10];
        let run = |noise| {
            let mut p = plant::by_name("car", None).unwrap();
            let init = p.reset_mean();
            rollout(p.as_mut(), &init, &actions, noise).unwrap()
        };
        let (clean, a, b, c) = (run(None), run(Some(1)), run(Some(1)), run(Some(2)));
        assert_eq!(clean.states, a.states);
        assert_eq!(clean.observations, clean.states);
        assert_ne!(a.observations, a.states);
        assert_eq!(a, b);
        assert_ne!(a.observations, c.observations);
    }

    #[test]
    fn stops_at_the_end_of_the_episode() {
        // The car starts at the goal: the first step ends the episode with the bonus.
        let mut p = plant::by_name("car", None).unwrap();
        let goal = [0.0, 0.0, -core::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0];
        let t = rollout(p.as_mut(), &goal, &vec![vec![0.0, 0.0]; 5], None).unwrap();
        assert_eq!((t.len(), t.done, t.unused_actions), (1, true, 4));
        assert!(t.rewards[0] > 290.0);
        // Clipped actions are recorded as applied; wrong lengths and bad states are errors.
        let mut p = plant::by_name("pendulum", None).unwrap();
        let t = rollout(p.as_mut(), &[3.0, 0.0], &[vec![4.0]], None).unwrap();
        assert_eq!(t.actions, vec![vec![1.0]]);
        let e = rollout(p.as_mut(), &[3.0, 0.0], &[vec![0.0], vec![0.0, 1.0]], None).unwrap_err();
        assert!(e.to_string().contains("action 2 has 2 components"), "{e}");
        assert!(rollout(p.as_mut(), &[3.0], &[vec![0.0]], None).is_err());
    }

    #[test]
    fn csv_layout() {
        let mut p = plant::by_name("pendulum", None).unwrap();
        let t = rollout(p.as_mut(), &[0.0, 0.0], &[vec![1.0], vec![-0.5]], None).unwrap();
        let mut buf = Vec::new();
        write_csv(&t, &mut buf).unwrap();
        let text = String::from_utf8(buf).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[0],
            "step,t,theta,omega,obs_cos_theta,obs_sin_theta,obs_omega,torque,reward,done"
        );
        assert_eq!(lines.len(), 3);
        let row: Vec<f64> = lines[1].split(',').map(|v| v.parse().unwrap()).collect();
        assert_eq!(row.len(), 10);
        assert_eq!((row[0], row[1]), (1.0, 0.05));
        // ω = 3/(m l²)·2·0.05 = 0.3, θ = 0.015; the values round-trip exactly.
        assert_eq!((row[2], row[3]), (t.states[0][0], t.states[0][1]));
        assert!((row[3] - 0.3).abs() < 1e-12);
        assert_eq!((row[7], row[8], row[9]), (1.0, t.rewards[0], 0.0));
        assert!(lines[2].starts_with("2,0.1,"));
    }

    #[test]
    fn init_parsing() {
        assert_eq!(
            parse_state("1, -2.5", &["a", "b"]).unwrap(),
            vec![1.0, -2.5]
        );
        assert!(
            parse_state("1", &["a", "b"])
                .unwrap_err()
                .to_string()
                .contains("needs 2 values")
        );
        assert!(
            parse_state("1,x", &["a", "b"])
                .unwrap_err()
                .to_string()
                .contains("b 'x'")
        );
        assert!(parse_state("1,nan", &["a", "b"]).is_err());
    }

    #[test]
    fn run_writes_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let actions = dir.path().join("a.csv");
        std::fs::write(&actions, "force\n1\n-1\n0\n").unwrap();
        let out = dir.path().join("t.csv");
        let args = RolloutArgs {
            plant: "sparse-cartpole".into(),
            task: "m0.4-l0.6".into(),
            init: Some("0,0.1,0,0".into()),
            actions: actions.clone(),
            out: Some(out.clone()),
            noise_seed: None,
            force: false,
        };
        run(&args).unwrap();
        let text = std::fs::read_to_string(&out).unwrap();
        // The result is there: not replaced without --force, never written over the actions it read.
        assert!(run(&args).unwrap_err().to_string().contains("--force"));
        let over_input = RolloutArgs {
            out: Some(actions.clone()),
            force: true,
            ..args.clone()
        };
        assert!(run(&over_input).unwrap_err().to_string().contains("inputs"));
        assert_eq!(
            std::fs::read_to_string(&actions).unwrap(),
            "force\n1\n-1\n0\n"
        );
        let args = RolloutArgs {
            force: true,
            ..args
        };
        assert_eq!(text.lines().count(), 4);
        assert!(text.starts_with("step,t,x,theta,x_dot,theta_dot,obs_x,"));
        // Errors: bad plant task, bad init, missing file.
        let bad = |f: &dyn Fn(&mut RolloutArgs)| {
            let mut a = args.clone();
            f(&mut a);
            run(&a).unwrap_err().to_string()
        };
        assert!(bad(&|a| a.task = "m0.4".into()).contains("unknown cart-pole task"));
        assert!(bad(&|a| a.init = Some("0,0".into())).contains("--init needs 4 values"));
        assert!(bad(&|a| a.actions = dir.path().join("missing.csv")).contains("cannot read"));
    }

    #[test]
    fn clap_parses_the_options() {
        use clap::Parser;
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            args: RolloutArgs,
        }
        let c = Cli::try_parse_from([
            "x",
            "--plant",
            "car",
            "--init",
            "-1,-1.4,1.5,0,0,0",
            "--actions",
            "a.csv",
            "--noise-seed",
            "3",
        ])
        .unwrap();
        assert_eq!(c.args.init.as_deref(), Some("-1,-1.4,1.5,0,0,0"));
        assert_eq!(
            (c.args.task.as_str(), c.args.noise_seed),
            ("default", Some(3))
        );
        assert!(Cli::try_parse_from(["x", "--plant", "boat", "--actions", "a.csv"]).is_err());
    }
}
