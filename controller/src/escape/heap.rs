//! An indexed binary min-heap over grid cells with decrease-key: at most one entry
//! per cell, so its storage (allocated once, one slot per cell) never grows.

/// Position value of a cell that is not in the heap.
const ABSENT: u32 = u32::MAX;

/// Min-heap of cell indices keyed by an `f32`.
#[derive(Debug, Clone)]
pub struct CellHeap {
    heap: Vec<u32>,
    key: Vec<f32>,
    pos: Vec<u32>,
}

impl CellHeap {
    /// A heap over `n` cells.
    pub fn new(n: usize) -> CellHeap {
        CellHeap {
            heap: Vec::with_capacity(n),
            key: vec![f32::INFINITY; n],
            pos: vec![ABSENT; n],
        }
    }

    /// Empties the heap (cost proportional to its length).
    pub fn clear(&mut self) {
        for &c in &self.heap {
            self.pos[c as usize] = ABSENT;
        }
        self.heap.clear();
    }

    /// Inserts `cell` with `key`, or lowers its key if it is present with a larger one.
    pub fn push_or_decrease(&mut self, cell: u32, key: f32) {
        let c = cell as usize;
        if self.pos[c] == ABSENT {
            self.key[c] = key;
            self.pos[c] = self.heap.len() as u32;
            self.heap.push(cell);
            self.sift_up(self.heap.len() - 1);
        } else if key < self.key[c] {
            self.key[c] = key;
            self.sift_up(self.pos[c] as usize);
        }
    }

    /// Removes and returns the cell with the smallest key.
    pub fn pop(&mut self) -> Option<u32> {
        let top = *self.heap.first()?;
        let last = self.heap.pop()?;
        self.pos[top as usize] = ABSENT;
        if !self.heap.is_empty() {
            self.heap[0] = last;
            self.pos[last as usize] = 0;
            self.sift_down(0);
        }
        Some(top)
    }

    fn k(&self, i: usize) -> f32 {
        self.key[self.heap[i] as usize]
    }

    fn swap(&mut self, i: usize, j: usize) {
        self.heap.swap(i, j);
        self.pos[self.heap[i] as usize] = i as u32;
        self.pos[self.heap[j] as usize] = j as u32;
    }

    fn sift_up(&mut self, mut i: usize) {
        while i > 0 {
            let p = (i - 1) / 2;
            if self.k(i) < self.k(p) {
                self.swap(i, p);
                i = p;
            } else {
                break;
            }
        }
    }

    fn sift_down(&mut self, mut i: usize) {
        let n = self.heap.len();
        loop {
            let (l, r) = (2 * i + 1, 2 * i + 2);
            let mut m = i;
            if l < n && self.k(l) < self.k(m) {
                m = l;
            }
            if r < n && self.k(r) < self.k(m) {
                m = r;
            }
            if m == i {
                break;
            }
            self.swap(i, m);
            i = m;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pops_in_key_order_with_decrease_key() {
        let mut h = CellHeap::new(10);
        for (c, k) in [(3, 5.0), (1, 2.0), (7, 9.0), (4, 1.0), (0, 3.0)] {
            h.push_or_decrease(c, k);
        }
        h.push_or_decrease(7, 0.5);
        h.push_or_decrease(1, 8.0); // not a decrease: ignored
        let order: Vec<u32> = std::iter::from_fn(|| h.pop()).collect();
        assert_eq!(order, vec![7, 4, 1, 0, 3]);
        assert!(h.pop().is_none());
    }
}
