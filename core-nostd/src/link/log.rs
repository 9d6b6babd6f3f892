//! Transition records and the car's fixed-capacity log ring buffer.
//!
//! Every control step of an episode appends one [`Transition`] `(observation, action, next observation)`.
//! Records get consecutive sequence numbers from 0 on, over the car's whole uptime, so that whoever pulls the
//! log can tell exactly what it got: a record is never delivered twice under two numbers, and a gap in the
//! numbers is a loss that is reported, never hidden.
//!
//! Overflow policy: when the ring is full, the **oldest** record is dropped to make room (the newest data is
//! worth most for adaptation) and [`LogRing::dropped`] counts every record lost that way. Records the host has
//! confirmed (`release`) are freed first-come, so a host that pulls regularly never loses anything.
//!
//! ```
//! use pacoh_core::link::log::{LogRing, Transition};
//! let mut log = LogRing::<2>::new();
//! for step in 0..3 {
//!     log.push(Transition::new(0, step, &[1.0], &[0.0], &[2.0], false).unwrap());
//! }
//! assert_eq!(log.dropped(), 1); // record 0 made room for record 2
//! assert_eq!(log.oldest_seq(), 1);
//! assert_eq!(log.next_seq(), 3);
//! ```

use heapless::Deque;
use serde::{Deserialize, Serialize};

use crate::control::{ActionVec, ObsVec};

/// One logged control step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// Sequence number in the log (set by [`LogRing::push`]).
    pub seq: u32,
    /// Episode counter of the car (from 0, over its uptime).
    pub episode: u32,
    /// Step within the episode.
    pub step: u32,
    /// Observation the action was chosen from.
    pub obs: ObsVec,
    /// Action applied.
    pub action: ActionVec,
    /// Observation one control period later.
    pub next_obs: ObsVec,
    /// The episode ended with this step.
    pub done: bool,
}

impl Transition {
    /// A record (sequence number 0 until logged); `None` if a vector exceeds [`crate::control::MAX_OBS`]/[`crate::control::MAX_ACTION`] or
    /// the observations differ in length.
    pub fn new(
        episode: u32,
        step: u32,
        obs: &[f32],
        action: &[f32],
        next_obs: &[f32],
        done: bool,
    ) -> Option<Self> {
        if obs.len() != next_obs.len() {
            return None;
        }
        Some(Self {
            seq: 0,
            episode,
            step,
            obs: ObsVec::from_slice(obs).ok()?,
            action: ActionVec::from_slice(action).ok()?,
            next_obs: ObsVec::from_slice(next_obs).ok()?,
            done,
        })
    }
}

/// A ring of at most `N` transitions (oldest dropped on overflow).
#[derive(Clone, Debug)]
pub struct LogRing<const N: usize> {
    records: Deque<Transition, N>,
    next_seq: u32,
    dropped: u32,
}

impl<const N: usize> Default for LogRing<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> LogRing<N> {
    /// An empty log.
    pub const fn new() -> Self {
        Self {
            records: Deque::new(),
            next_seq: 0,
            dropped: 0,
        }
    }

    /// Appends `t` under the next sequence number (returned), dropping the oldest record if full.
    pub fn push(&mut self, mut t: Transition) -> u32 {
        if self.records.is_full() && self.records.pop_front().is_some() {
            self.dropped = self.dropped.saturating_add(1);
        }
        t.seq = self.next_seq;
        self.next_seq = self.next_seq.wrapping_add(1);
        let seq = t.seq;
        // Cannot fail: a slot was freed above if the ring was full (N = 0 keeps nothing).
        let _ = self.records.push_back(t);
        seq
    }

    /// Sequence number of the oldest record held (= [`Self::next_seq`] when empty).
    pub fn oldest_seq(&self) -> u32 {
        self.records.front().map_or(self.next_seq, |t| t.seq)
    }

    /// Sequence number the next record will get.
    pub fn next_seq(&self) -> u32 {
        self.next_seq
    }

    /// Records lost to overflow since boot.
    pub fn dropped(&self) -> u32 {
        self.dropped
    }

    /// Records held.
    pub fn len(&self) -> usize {
        self.records.len()
    }

    /// No records held.
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    /// Capacity.
    pub const fn capacity(&self) -> usize {
        N
    }

    /// The records with sequence number `≥ from`, oldest first.
    pub fn since(&self, from: u32) -> impl Iterator<Item = &Transition> {
        self.records.iter().filter(move |t| t.seq >= from)
    }

    /// The records of episode `episode` at the end of the ring (its newest ones, oldest first): during an
    /// episode, the transitions it has logged so far that the ring still holds.
    pub fn episode_tail(&self, episode: u32) -> Recent<'_> {
        let n = self
            .records
            .iter()
            .rev()
            .take_while(|t| t.episode == episode)
            .count();
        let (older, newer) = self.records.as_slices();
        Recent::new(older, newer).last(n)
    }

    /// Frees every record with sequence number `< upto` (the host has stored them).
    pub fn release(&mut self, upto: u32) {
        while self.records.front().is_some_and(|t| t.seq < upto) {
            let _ = self.records.pop_front();
        }
    }
}

/// A run of consecutive records, oldest first, borrowed from a ring (which may hold them in two pieces) or
/// from any slice: what a controller adapts on ([`crate::device::firmware::ModelPolicy::act`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct Recent<'a> {
    older: &'a [Transition],
    newer: &'a [Transition],
}

impl<'a> Recent<'a> {
    /// The records of `older`, then those of `newer`.
    pub fn new(older: &'a [Transition], newer: &'a [Transition]) -> Self {
        Self { older, newer }
    }

    /// Number of records.
    pub fn len(&self) -> usize {
        self.older.len() + self.newer.len()
    }

    /// No records.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The last `min(m, len)` records.
    pub fn last(self, m: usize) -> Self {
        let skip = self.len().saturating_sub(m);
        let from_older = skip.min(self.older.len());
        Self {
            older: self.older.get(from_older..).unwrap_or_default(),
            newer: self.newer.get(skip - from_older..).unwrap_or_default(),
        }
    }

    /// The records, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &'a Transition> + use<'a> {
        self.older.iter().chain(self.newer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(step: u32) -> Transition {
        Transition::new(0, step, &[step as f32], &[0.5], &[step as f32 + 1.0], false).unwrap()
    }

    #[test]
    fn overflow_drops_the_oldest_and_counts() {
        let mut log = LogRing::<4>::new();
        for s in 0..10 {
            assert_eq!(log.push(rec(s)), s);
        }
        assert_eq!(log.len(), 4);
        assert_eq!(log.dropped(), 6);
        let seqs: Vec<u32> = log.since(0).map(|t| t.seq).collect();
        assert_eq!(seqs, [6, 7, 8, 9]);
        assert_eq!(log.since(8).count(), 2);
        // Records keep their contents with their numbers.
        assert!(log.since(0).all(|t| t.obs[0] == t.seq as f32));
    }

    #[test]
    fn release_frees_space_without_counting_drops() {
        let mut log = LogRing::<3>::new();
        for s in 0..3 {
            log.push(rec(s));
        }
        log.release(2);
        assert_eq!(log.oldest_seq(), 2);
        log.push(rec(3));
        log.push(rec(4));
        assert_eq!(log.dropped(), 0);
        log.release(100);
        assert!(log.is_empty());
        assert_eq!(log.oldest_seq(), 5);
    }

    #[test]
    fn the_episode_tail_is_the_newest_records_of_one_episode() {
        let mut log = LogRing::<5>::new();
        for (episode, step) in [(0, 0), (0, 1), (1, 0), (1, 1), (1, 2), (1, 3), (2, 0)] {
            log.push(Transition::new(episode, step, &[0.0], &[0.0], &[1.0], false).unwrap());
        }
        // The ring wrapped: it holds (1,1), (1,2), (1,3), (2,0) after (1,0) went; episode 2 has one.
        assert_eq!(log.episode_tail(2).len(), 1);
        let t = log.episode_tail(2);
        assert_eq!(t.iter().map(|t| t.seq).collect::<Vec<_>>(), [6]);
        assert!(log.episode_tail(1).is_empty(), "not the episode at the end");
        let all = {
            let (a, b) = log.records.as_slices();
            Recent::new(a, b)
        };
        let seqs = |r: Recent<'_>| r.iter().map(|t| t.seq).collect::<Vec<_>>();
        assert_eq!(seqs(all), [2, 3, 4, 5, 6]);
        assert_eq!(seqs(all.last(3)), [4, 5, 6]);
        assert_eq!(seqs(all.last(9)), [2, 3, 4, 5, 6]);
        assert!(all.last(0).is_empty());
        // Split anywhere between its two pieces, the same records.
        let flat: Vec<Transition> = all.iter().cloned().collect();
        for split in 0..=flat.len() {
            let r = Recent::new(&flat[..split], &flat[split..]);
            assert_eq!(seqs(r.last(3)), [4, 5, 6]);
        }
    }

    #[test]
    fn bad_records_are_refused() {
        assert!(Transition::new(0, 0, &[0.0; 9], &[0.0], &[0.0; 9], false).is_none());
        assert!(Transition::new(0, 0, &[0.0; 2], &[0.0; 5], &[0.0; 2], false).is_none());
        assert!(Transition::new(0, 0, &[0.0; 2], &[0.0], &[0.0; 3], false).is_none());
    }
}
