//! A pool of lists kept between a [`crate::Locator`]'s calls, so that a
//! call on a cloud like the last allocates nothing, and the lock helpers
//! its users share.

use std::sync::{Mutex, MutexGuard, PoisonError};

/// The value behind `m` (a panic elsewhere is passed on by rayon's scope,
/// so a poisoned lock still holds whole values).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The value behind `m` where the caller holds it alone (`&mut`: no locking).
pub(crate) fn lock_mut<T>(m: &mut Mutex<T>) -> &mut T {
    m.get_mut().unwrap_or_else(PoisonError::into_inner)
}

/// Lists kept for reuse between the calls of a [`crate::Locator`]: cell
/// lists (a plane's members, a split's parts, a surface's cells and filled
/// cells) and lists of surfaces. Each stage takes a list of the size it
/// needs and gives back what it no longer holds, and the call gives back
/// its surfaces at the end, so a call on a cloud like the last allocates
/// none. (Written here: an arena crate would change the lists' type, and
/// `Surface`'s lists are public `Vec`s.) Behind a lock: the stages take and
/// give from rayon's threads.
pub(crate) struct Pool<T>(Mutex<Shelf<T>>);

/// What a [`Pool`] holds.
struct Shelf<T> {
    lists: Vec<Vec<T>>,
    /// Lists out of the pool now (those made elsewhere and given count
    /// too), and at most during this call.
    out: isize,
    peak: isize,
    /// The peaks of the last calls ([`Pool::trim`]).
    peaks: [isize; PEAKS],
    call: usize,
}

/// Calls whose largest need a [`Pool`] keeps lists for.
const PEAKS: usize = 8;

impl<T> Default for Pool<T> {
    fn default() -> Self {
        Self(Mutex::new(Shelf {
            lists: Vec::new(),
            out: 0,
            peak: 0,
            peaks: [0; PEAKS],
            call: 0,
        }))
    }
}

impl<T> Pool<T> {
    /// An empty list with room for `n` items: the smallest kept one that
    /// has it, else the largest kept one grown (a list only ever grows, so
    /// the lists come to fit the calls' needs), else a new one.
    pub(crate) fn take(&self, n: usize) -> Vec<T> {
        let mut shelf = lock(&self.0);
        shelf.out += 1;
        shelf.peak = shelf.peak.max(shelf.out);
        let kept = &mut shelf.lists;
        let mut fit: Option<(usize, usize)> = None;
        let mut largest: Option<(usize, usize)> = None;
        for (i, v) in kept.iter().enumerate() {
            let c = v.capacity();
            if c >= n && fit.is_none_or(|(_, f)| c < f) {
                fit = Some((i, c));
            }
            if largest.is_none_or(|(_, l)| c > l) {
                largest = Some((i, c));
            }
        }
        match fit.or(largest) {
            Some((i, _)) => {
                let mut v = kept.swap_remove(i);
                drop(shelf);
                v.reserve(n);
                v
            }
            None => Vec::with_capacity(n),
        }
    }

    /// Keeps `v` (emptied) for a later [`Pool::take`]; one that never
    /// allocated is dropped.
    pub(crate) fn give(&self, mut v: Vec<T>) {
        if v.capacity() > 0 {
            v.clear();
            let mut shelf = lock(&self.0);
            shelf.out -= 1;
            shelf.lists.push(v);
        }
    }

    /// Ends a call: keeps as many lists as the last calls had out at once
    /// (the largest), dropping the smallest of the rest. Lists made
    /// elsewhere and given (a surface copied where a registered size asks
    /// for alternatives) would otherwise pile up call after call.
    pub(crate) fn trim(&mut self) {
        let shelf = lock_mut(&mut self.0);
        let at = shelf.call % PEAKS;
        shelf.peaks[at] = shelf.peak;
        shelf.call += 1;
        let keep = shelf.peaks.iter().copied().max().unwrap_or(0).max(0) as usize;
        if shelf.lists.len() > keep {
            shelf
                .lists
                .sort_unstable_by_key(|v| std::cmp::Reverse(v.capacity()));
            shelf.lists.truncate(keep);
        }
        (shelf.out, shelf.peak) = (0, 0);
    }

    /// Lists kept now.
    #[cfg(test)]
    fn len(&self) -> usize {
        lock(&self.0).lists.len()
    }
}

impl<T: Copy> Pool<T> {
    /// A kept list holding a copy of `items`.
    pub(crate) fn copy(&self, items: &[T]) -> Vec<T> {
        let mut v = self.take(items.len());
        v.extend_from_slice(items);
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pool keeps the lists its calls need at most, not those made
    /// elsewhere and given to it call after call; and it hands out the
    /// smallest list that holds what is asked for.
    #[test]
    fn a_pool_keeps_what_its_calls_need() {
        let mut pool = Pool::<u32>::default();
        for call in 0..20 {
            let a = pool.take(10);
            let b = pool.take(20);
            assert!(a.capacity() >= 10 && b.capacity() >= 20);
            pool.give(b);
            pool.give(a);
            pool.give(vec![1, 2, 3]);
            pool.trim();
            assert_eq!(pool.len(), 2, "call {call}");
        }
        let small = pool.take(5);
        assert!(small.capacity() < 20, "{}", small.capacity());
    }
}
