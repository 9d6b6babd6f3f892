//! Transitions, the unit of data every agent learns from, a test task's history of them episode by
//! episode, and their dataset.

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

/// A test task's transitions so far, in order, and where its episodes end.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct History {
    transitions: Vec<Transition>,
    /// One past the last transition of every episode.
    ends: Vec<usize>,
}

impl History {
    /// Appends the transitions of the next episode.
    pub fn push_episode(&mut self, episode: Vec<Transition>) {
        self.transitions.extend(episode);
        self.ends.push(self.transitions.len());
    }

    /// Every transition so far, episode after episode.
    pub fn transitions(&self) -> &[Transition] {
        &self.transitions
    }

    /// The history as a dataset of one task labelled `label`: observation + action → change of the
    /// observation, columns `s0…`, `a0…` → `s0…`, with every point's episode number.
    pub fn dataset(&self, label: &str, ds: usize, da: usize) -> Dataset {
        let mut d = dataset_of(label, &self.transitions, ds, da);
        let mut episodes = Vec::with_capacity(self.transitions.len());
        let mut start = 0;
        for (e, &end) in self.ends.iter().enumerate() {
            episodes.extend(std::iter::repeat_n(e as u32, end - start));
            start = end;
        }
        d.tasks[0].episodes = Some(episodes);
        d
    }
}

/// Transitions of one task as a dataset: observation + action → change of the observation, columns
/// `s0…`, `a0…` → `s0…` (no episode numbers; [`History::dataset`] has them).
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

#[cfg(test)]
mod tests {
    use super::*;

    fn step(s: f32, a: f32) -> Transition {
        Transition {
            obs: vec![s],
            action: vec![a],
            next_obs: vec![s + a],
        }
    }

    #[test]
    fn a_history_numbers_its_episodes_even_where_one_starts_where_the_last_ended() {
        let mut h = History::default();
        h.push_episode(vec![step(0.0, 1.0), step(1.0, 1.0)]);
        // starts at the state the first episode ended in: no break in the chain tells it apart
        h.push_episode(vec![step(2.0, -1.0)]);
        h.push_episode(Vec::new());
        h.push_episode(vec![step(5.0, 0.5)]);
        assert_eq!(h.transitions().len(), 4);
        let d = h.dataset("t", 1, 1);
        assert_eq!(d.tasks[0].episodes.as_deref(), Some(&[0u32, 0, 1, 3][..]));
        assert_eq!(d.tasks[0].x, [0.0, 1.0, 1.0, 1.0, 2.0, -1.0, 5.0, 0.5]);
        assert_eq!(d.tasks[0].y, [1.0, 1.0, -1.0, 0.5]);
    }
}
