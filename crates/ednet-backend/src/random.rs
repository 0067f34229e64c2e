//! One thread at a time on the CPU backends' random generator.
//!
//! burn-flex (like burn-ndarray) draws every random tensor from one generator shared by the
//! whole process, which `Device::seed` resets. A seed followed by draws therefore gives the
//! same values only if no other thread draws in between: two networks initialised from the
//! same seed on two threads at once can each get a mix of the other's sequence.
//! [`exclusive_draws`] closes that window for every caller that goes through it;
//! `EdNet::new_seeded` does.

use std::cell::Cell;
use std::sync::{Mutex, PoisonError};

static GENERATOR: Mutex<()> = Mutex::new(());

thread_local! {
    /// Whether this thread is inside [`exclusive_draws`] already.
    static HELD: Cell<bool> = const { Cell::new(false) };
}

/// Runs `draw` while no other thread runs inside `exclusive_draws`, so that seeding and
/// drawing inside it give the same values whatever other threads do (if they draw through
/// this function too). Nested calls on one thread run inside the outer one's turn.
pub fn exclusive_draws<T>(draw: impl FnOnce() -> T) -> T {
    if HELD.get() {
        return draw();
    }
    let _turn = GENERATOR.lock().unwrap_or_else(PoisonError::into_inner);
    HELD.set(true);
    // Declared after `_turn`, so dropped first: the flag clears before the lock opens, on
    // return and on unwinding alike.
    let _release = ClearOnDrop;
    draw()
}

struct ClearOnDrop;

impl Drop for ClearOnDrop {
    fn drop(&mut self) {
        HELD.set(false);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::time::Duration;

    #[test]
    fn nested_calls_on_one_thread_do_not_wait_for_themselves() {
        assert_eq!(exclusive_draws(|| exclusive_draws(|| 7)), 7);
        assert!(!HELD.get());
    }

    #[test]
    fn two_threads_never_draw_at_once() {
        static INSIDE: AtomicUsize = AtomicUsize::new(0);
        static MOST: AtomicUsize = AtomicUsize::new(0);
        let threads: Vec<_> = (0..4)
            .map(|_| {
                std::thread::spawn(|| {
                    for _ in 0..20 {
                        exclusive_draws(|| {
                            let now = INSIDE.fetch_add(1, Ordering::SeqCst) + 1;
                            MOST.fetch_max(now, Ordering::SeqCst);
                            std::thread::sleep(Duration::from_micros(200));
                            INSIDE.fetch_sub(1, Ordering::SeqCst);
                        });
                    }
                })
            })
            .collect();
        for t in threads {
            t.join().unwrap();
        }
        assert_eq!(MOST.load(Ordering::SeqCst), 1);
    }

    #[test]
    fn a_panic_inside_leaves_the_turn_to_the_next_caller() {
        let caught = std::panic::catch_unwind(|| exclusive_draws(|| panic!("drawing failed")));
        assert!(caught.is_err());
        assert!(!HELD.get());
        let other = std::thread::spawn(|| exclusive_draws(|| 3)).join().unwrap();
        assert_eq!(other, 3);
    }
}
