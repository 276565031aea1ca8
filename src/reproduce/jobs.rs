//! Independent jobs of a run, on rayon's pool.
//!
//! Every job of the protocol (a collection, a training and its evaluation,
//! a study) draws from its own seeds and works on its own copies, so the
//! jobs can run on any number of threads and give what a loop on one
//! thread gives: results are gathered in item order, and the first error
//! in item order is the one returned.

use std::sync::Mutex;

use rayon::prelude::*;

use crate::Result;

/// `f` of every item, on rayon's pool, in item order.
pub(super) fn par_map<T: Send, R: Send>(
    items: Vec<T>,
    f: impl Fn(T) -> Result<R> + Sync + Send,
) -> Result<Vec<R>> {
    let out: Vec<Result<R>> = items.into_par_iter().map(f).collect();
    out.into_iter().collect()
}

/// [`par_map`] for jobs that each need a mutable copy of `shared` (a
/// network, which is `Send` but not `Sync`): one copy per piece of work
/// rayon splits off, not one per item. Only for jobs whose result does not
/// depend on what earlier jobs left in the copy.
pub(super) fn par_map_with<S: Clone + Send, T: Send, R: Send>(
    items: Vec<T>,
    shared: &S,
    f: impl Fn(&mut S, T) -> Result<R> + Sync + Send,
) -> Result<Vec<R>> {
    let source = Mutex::new(shared.clone());
    let copy = || match source.lock() {
        Ok(s) => s.clone(),
        Err(poisoned) => poisoned.into_inner().clone(),
    };
    let out: Vec<Result<R>> = items.into_par_iter().map_init(copy, &f).collect();
    out.into_iter().collect()
}

/// Two jobs at once; the first one's error wins.
pub(super) fn join<A: Send, B: Send>(
    a: impl FnOnce() -> Result<A> + Send,
    b: impl FnOnce() -> Result<B> + Send,
) -> Result<(A, B)> {
    let (a, b) = rayon::join(a, b);
    Ok((a?, b?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Error;

    #[test]
    fn results_keep_item_order_and_the_first_error_wins() {
        let squares = par_map((0..100u64).collect(), |i| Ok(i * i)).unwrap();
        assert_eq!(squares, (0..100u64).map(|i| i * i).collect::<Vec<_>>());
        let fail = |i: u64| -> Result<u64> {
            if i % 10 == 7 {
                Err(Error::Inconsistent(format!("item {i}")))
            } else {
                Ok(i)
            }
        };
        for _ in 0..5 {
            let e = par_map((0..100u64).collect(), fail)
                .unwrap_err()
                .to_string();
            assert!(e.contains("item 7"), "{e}");
        }
        // Each job's copy starts as `shared`: mutating it changes no result
        // here, so any split gives the same answers.
        let sums = par_map_with((0..100u64).collect(), &vec![0u64; 3], |scratch, i| {
            scratch[0] = i;
            Ok(scratch[0] + scratch[1] + i)
        })
        .unwrap();
        assert_eq!(sums, (0..100u64).map(|i| 2 * i).collect::<Vec<_>>());
        let e = par_map_with((0..100u64).collect(), &(), |_, i| fail(i))
            .unwrap_err()
            .to_string();
        assert!(e.contains("item 7"), "{e}");
        let e = join(|| fail(17), || fail(27)).unwrap_err().to_string();
        assert!(e.contains("item 17"), "{e}");
        assert_eq!(join(|| fail(1), || fail(2)).unwrap(), (1, 2));
    }
}
