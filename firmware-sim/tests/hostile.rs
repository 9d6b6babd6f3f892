//! The subcommands of `firmware-sim` with generated bad arguments and bad files (the harness of
//! `pacoh_tests::hostile`): no panic, abort or hang, one-line errors, no existing file changed. `serve`
//! (which waits for clients by design) and `qemu` (which builds the firmware first, minutes) are checked by
//! their own tests instead (`serve`: `src/serve.rs`, `tests/vmcu_arch.rs`; `qemu`: the workspace's QEMU tests).

use std::path::Path;

use pacoh_tests::hostile::{Template, Workdir, run_suite};

const TEMPLATES: &[Template] = &[
    Template {
        args: &[
            "collect",
            "--plant",
            "pendulum",
            "--setting",
            "default,random-2",
            "--episodes",
            "1",
            "--max-steps",
            "5",
            "--seed",
            "3",
            "--noise-scale",
            "0.4",
            "--out",
            "[logs]",
        ],
        valid: true,
    },
    Template {
        args: &[
            "collect",
            "--plant",
            "car",
            "--random-tasks",
            "2",
            "--transitions",
            "12",
            "--policy",
            "scripted",
            "--out",
            "[carlogs]",
        ],
        valid: true,
    },
    Template {
        args: &[
            "rollout",
            "--plant",
            "pendulum",
            "--task",
            "random-4",
            "--init",
            "0.5,0",
            "--actions",
            "{actions}",
            "--out",
            "[traj.csv]",
            "--noise-seed",
            "2",
        ],
        valid: true,
    },
    Template {
        args: &[
            "plan",
            "--plant",
            "cartpole",
            "--episodes",
            "1",
            "--horizon",
            "3",
            "--population",
            "8",
            "--elites",
            "2",
            "--iterations",
            "1",
            "--seed",
            "1",
        ],
        valid: true,
    },
    Template {
        args: &["plants"],
        valid: true,
    },
];

#[test]
fn every_subcommand_survives_bad_arguments_and_bad_files() {
    let dir = tempfile::tempdir().unwrap();
    let actions = dir.path().join("actions.csv");
    std::fs::write(&actions, "torque\n1\n-1\n0.5\n").unwrap();
    let work = Workdir {
        dir: dir.path().to_path_buf(),
        files: vec![("actions", actions)],
    };
    run_suite(
        Path::new(env!("CARGO_BIN_EXE_firmware-sim")),
        &work,
        TEMPLATES,
        60,
    );
}
