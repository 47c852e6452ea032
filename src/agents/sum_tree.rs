//! A sum tree: a complete binary tree whose leaves hold non-negative priorities and whose every
//! inner node holds the sum of its two children, so the root is the total. Setting a leaf and
//! finding the leaf where a prefix sum falls are both O(log n): what proportional prioritized
//! replay (Schaul et al. 2016, appendix B.2.1) needs to sample transition i with probability
//! p_i / sum_k p_k from a large buffer.
//!
//! The leaves sit at `size..2 * size` of one array (`size` the capacity rounded up to a power of
//! two; node k's children are 2k and 2k + 1, the root is node 1). An inner node is always
//! recomputed as the sum of its children, never adjusted by a difference, so its value depends
//! only on the leaves below it, not on the order of the updates that set them: a tree rebuilt
//! from saved leaves is the same tree, bit for bit.

#[derive(Clone, Debug, PartialEq)]
pub struct SumTree {
    /// Number of leaves in use (the buffer's capacity).
    capacity: usize,
    /// First leaf's index: the capacity rounded up to a power of two.
    size: usize,
    nodes: Vec<f64>,
}

impl SumTree {
    /// A tree of `capacity` leaves, all 0.
    pub fn new(capacity: usize) -> Self {
        let size = capacity.max(1).next_power_of_two();
        Self { capacity, size, nodes: vec![0.0; 2 * size] }
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The sum of all leaves.
    pub fn total(&self) -> f64 {
        self.nodes[1]
    }

    /// Leaf `i`'s priority.
    pub fn get(&self, i: usize) -> f64 {
        assert!(i < self.capacity, "leaf {i} of a sum tree of {}", self.capacity);
        self.nodes[self.size + i]
    }

    /// Sets leaf `i` to `priority` (finite, >= 0) and the sums above it.
    pub fn set(&mut self, i: usize, priority: f64) {
        assert!(i < self.capacity, "leaf {i} of a sum tree of {}", self.capacity);
        assert!(priority.is_finite() && priority >= 0.0, "a priority must be finite and >= 0, got {priority}");
        let mut node = self.size + i;
        self.nodes[node] = priority;
        while node > 1 {
            node /= 2;
            self.nodes[node] = self.nodes[2 * node] + self.nodes[2 * node + 1];
        }
    }

    /// The leaf where the running sum of the leaves, left to right, first exceeds `prefix`: leaf
    /// i for `prefix` in [p_0 + ... + p_{i-1}, p_0 + ... + p_i). A `prefix` at or past the total
    /// (rounding) gives the last leaf with a priority; the tree must not be all zeros. A subtree of
    /// sum 0 is never entered, so a leaf of priority 0 is never found.
    pub fn find(&self, prefix: f64) -> usize {
        assert!(self.total() > 0.0, "sampling from a sum tree whose priorities are all 0");
        let mut prefix = prefix.max(0.0);
        let mut node = 1;
        while node < self.size {
            let (left, right) = (2 * node, 2 * node + 1);
            if prefix < self.nodes[left] || self.nodes[right] == 0.0 {
                node = left;
            } else {
                prefix -= self.nodes[left];
                node = right;
            }
        }
        node - self.size
    }

    /// Leaves `0..len`, for saving.
    pub fn leaves(&self, len: usize) -> &[f64] {
        &self.nodes[self.size..self.size + len.min(self.capacity)]
    }

    /// Sets leaves `0..priorities.len()` (the rest 0) and recomputes every sum: the inverse of
    /// [`leaves`](Self::leaves).
    pub fn rebuild(&mut self, priorities: &[f64]) {
        assert!(priorities.len() <= self.capacity, "{} priorities for a sum tree of {}", priorities.len(), self.capacity);
        self.nodes.iter_mut().for_each(|n| *n = 0.0);
        self.nodes[self.size..self.size + priorities.len()].copy_from_slice(priorities);
        for node in (1..self.size).rev() {
            self.nodes[node] = self.nodes[2 * node] + self.nodes[2 * node + 1];
        }
    }
}
