//! The replay buffer of imagined transitions (a ring of fixed capacity).

/// A FIFO buffer of imagined transitions, stored flat.
#[derive(Clone, Debug)]
pub(super) struct Replay {
    pub(super) ds: usize,
    pub(super) m: usize,
    pub(super) cap: usize,
    pub(super) len: usize,
    pub(super) head: usize,
    pub(super) obs: Vec<f32>,
    pub(super) act: Vec<f32>,
    pub(super) rew: Vec<f32>,
    pub(super) next: Vec<f32>,
    pub(super) done: Vec<f32>,
}

impl Replay {
    pub(super) fn new(ds: usize, m: usize, cap: usize) -> Self {
        Self {
            ds,
            m,
            cap,
            len: 0,
            head: 0,
            obs: Vec::new(),
            act: Vec::new(),
            rew: Vec::new(),
            next: Vec::new(),
            done: Vec::new(),
        }
    }

    pub(super) fn push(&mut self, s: &[f32], a: &[f32], r: f32, s2: &[f32], done: bool) {
        let d = if done { 1.0 } else { 0.0 };
        if self.len < self.cap {
            self.obs.extend_from_slice(s);
            self.act.extend_from_slice(a);
            self.rew.push(r);
            self.next.extend_from_slice(s2);
            self.done.push(d);
            self.len += 1;
        } else {
            let (i, ds, m) = (self.head, self.ds, self.m);
            self.obs[i * ds..(i + 1) * ds].copy_from_slice(s);
            self.act[i * m..(i + 1) * m].copy_from_slice(a);
            self.rew[i] = r;
            self.next[i * ds..(i + 1) * ds].copy_from_slice(s2);
            self.done[i] = d;
        }
        self.head = (self.head + 1) % self.cap;
    }

    pub(super) fn clear(&mut self) {
        *self = Self::new(self.ds, self.m, self.cap);
    }
}
