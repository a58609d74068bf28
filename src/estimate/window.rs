//! The last `G` observed transitions (SPEC sec. 4, `G = 20`), in a fixed-capacity ring
//! buffer: pushing never allocates, so the estimators cost no heap traffic per step.
use super::Transition;

/// Largest window the buffer holds.
pub const MAX_WINDOW: usize = 64;

/// Ring buffer of the most recent `capacity` transitions.
#[derive(Debug, Clone)]
pub struct Window {
    buf: [Transition; MAX_WINDOW],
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

    /// Appends a transition, dropping the oldest when full.
    pub fn push(&mut self, t: Transition) {
        if self.len < self.capacity {
            self.buf[(self.head + self.len) % self.capacity] = t;
            self.len += 1;
        } else {
            self.buf[self.head] = t;
            self.head = (self.head + 1) % self.capacity;
        }
    }

    /// The stored transitions, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &Transition> + '_ {
        (0..self.len).map(move |i| &self.buf[(self.head + i) % self.capacity])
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
            w.push(tr(i));
        }
        assert_eq!(w.iter().map(|t| t.u2).collect::<Vec<_>>(), vec![0.0, 1.0]);
        for i in 2..7 {
            w.push(tr(i));
        }
        assert_eq!(w.len(), 3);
        assert_eq!(
            w.iter().map(|t| t.u2).collect::<Vec<_>>(),
            vec![4.0, 5.0, 6.0]
        );
        w.clear();
        assert_eq!(w.iter().count(), 0);
        assert_eq!(Window::new(1000).capacity(), MAX_WINDOW);
    }
}
