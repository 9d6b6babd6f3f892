//! Transitions, the unit of data every agent learns from, and their dataset.

use pacoh_learn::data::{Dataset, Task};

/// One step of a plant: the observation, the action taken, and the observation after it.
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    /// Observation before the action.
    pub obs: Vec<f32>,
    /// The action.
    pub action: Vec<f32>,
    /// Observation after the action.
    pub next_obs: Vec<f32>,
}

/// Transitions of one task as a dataset: observation + action → change of the observation, columns
/// `s0…`, `a0…` → `s0…`.
pub fn dataset_of(label: &str, trans: &[Transition], ds: usize, da: usize) -> Dataset {
    let mut t = Task {
        label: label.to_string(),
        x: Vec::new(),
        y: Vec::new(),
        episodes: None,
    };
    for tr in trans {
        t.x.extend(tr.obs.iter().chain(&tr.action));
        t.y.extend(tr.next_obs.iter().zip(&tr.obs).map(|(n, o)| n - o));
    }
    let names = |p: &str, k: usize| (0..k).map(|i| format!("{p}{i}")).collect::<Vec<_>>();
    let mut input_names = names("s", ds);
    input_names.extend(names("a", da));
    Dataset {
        input_names,
        output_names: names("s", ds),
        target: pacoh_core::Target::Delta,
        tasks: vec![t],
    }
}
