//! The last `G` observed transitions (SPEC sec. 4, `G = 20`), in a fixed-capacity ring
//! buffer: pushing never allocates, so the estimators cost no heap traffic per step.
use super::features::{mean, Features};
use super::Transition;
use crate::model::Scenario;

/// Largest window the buffer holds.
pub const MAX_WINDOW: usize = 64;

/// Ring buffer of the most recent `capacity` transitions.
#[derive(Debug, Clone)]
pub struct Window {
    buf: [Transition; MAX_WINDOW],
    /// Each transition's observed features, computed once as it comes in (the estimators take
    /// their mean at every step).
    observed: [Features; MAX_WINDOW],
    capacity: usize,
    len: usize,
    /// Index of the oldest element.
    head: usize,
}

impl Window {
    /// An empty window of `capacity` (clamped to `1..=MAX_WINDOW`; settings validate it).
    pub fn new(capacity: usize) -> Self {
        Window {
            buf: [Transition::default(); MAX_WINDOW],
            observed: [[0.0; 3]; MAX_WINDOW],
            capacity: capacity.clamp(1, MAX_WINDOW),
            len: 0,
            head: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn clear(&mut self) {
        self.len = 0;
        self.head = 0;
    }

    /// Appends a transition observed in `sc`, dropping the oldest when full.
    pub fn push(&mut self, sc: &Scenario, t: Transition) {
        let slot = if self.len < self.capacity {
            self.len += 1;
            (self.head + self.len - 1) % self.capacity
        } else {
            let oldest = self.head;
            self.head = (self.head + 1) % self.capacity;
            oldest
        };
        self.buf[slot] = t;
        self.observed[slot] = t.observed(sc);
    }

    /// Mean observed features of the stored transitions, summed oldest first (zeros if empty).
    pub fn mean_observed(&self) -> Features {
        let (older, newer) = self.runs();
        mean(
            self.observed[older]
                .iter()
                .chain(&self.observed[newer])
                .copied(),
        )
    }

    /// The stored transitions, oldest first: the ring's two runs, without an index modulo
    /// per element (the estimators iterate the window once per iteration).
    pub fn iter(&self) -> impl Iterator<Item = &Transition> + '_ {
        let (older, newer) = self.runs();
        self.buf[older].iter().chain(&self.buf[newer])
    }

    /// The ring's slots from the oldest to the end of the buffer, then from its start.
    fn runs(&self) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        let first = (self.capacity - self.head).min(self.len);
        (self.head..self.head + first, 0..self.len - first)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::MpcState;

    fn tr(i: usize) -> Transition {
        let x = MpcState {
            d1: i as f64,
            v1: 0.0,
            d2: 0.0,
            v2: 0.0,
        };
        Transition {
            x,
            u2: i as f64,
            next: x,
        }
    }

    #[test]
    fn keeps_the_last_capacity_items_in_order() {
        let mut w = Window::new(3);
        assert!(w.is_empty());
        for i in 0..2 {
            w.push(&Scenario::default(), tr(i));
        }
        assert_eq!(w.iter().map(|t| t.u2).collect::<Vec<_>>(), vec![0.0, 1.0]);
        for i in 2..7 {
            w.push(&Scenario::default(), tr(i));
        }
        assert_eq!(w.len(), 3);
        assert_eq!(
            w.iter().map(|t| t.u2).collect::<Vec<_>>(),
            vec![4.0, 5.0, 6.0]
        );
        // the cached features are each transition's, summed oldest first
        let sc = Scenario::default();
        let mut sum = [0.0; 3];
        for t in w.iter() {
            let f = t.observed(&sc);
            (0..3).for_each(|k| sum[k] += f[k]);
        }
        let want = sum.map(|s| s / 3.0);
        assert_eq!(w.mean_observed().map(f64::to_bits), want.map(f64::to_bits));
        w.clear();
        assert_eq!(w.iter().count(), 0);
        assert_eq!(w.mean_observed(), [0.0; 3]);
        assert_eq!(Window::new(1000).capacity(), MAX_WINDOW);
    }
}
