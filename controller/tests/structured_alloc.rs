//! The structured QP backend does not allocate in `update` or `solve`
//! (counting global allocator, counted on this thread only).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::{Duration, Instant};

use controller::Controller;
use controller::qp::QpSolver;
use controller::qp::{StructuredOptions, StructuredQp};

struct Counting;

thread_local! {
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static A: Counting = Counting;

fn allocs() -> u64 {
    COUNT.with(|c| c.get())
}

#[test]
fn update_and_solve_do_not_allocate() {
    for name in ["uav_cluttered.toml", "ball_plate_t1.toml"] {
        let s = controller::testing::load(name);
        let mut ctl = Controller::from_scenario(&s).expect("design");
        let x = s.plant.x0.clone();
        ctl.step(&x, &[], &s.controller.target, Duration::from_secs(5));
        let qp = ctl.problem().qp.clone();
        let mut st = StructuredQp::new(&qp, StructuredOptions::default()).expect("structure");
        // every 7th inequality entry of A moved a little (the in-place update), a
        // lot (the in-place update re-equilibrates those rows), and a lot with q
        // moved too (the full re-equilibration)
        let (mut near, mut rows) = (qp.clone(), qp.clone());
        for t in (0..qp.a.nzval.len()).step_by(7) {
            if qp.a.rowval[t] >= qp.n_eq {
                near.a.nzval[t] *= 1.01;
                rows.a.nzval[t] *= 3.0;
            }
        }
        let mut far = rows.clone();
        for v in far.q.iter_mut() {
            *v *= 1.5;
        }
        let before = allocs();
        assert!(before > 0, "the counting allocator is live");
        for k in 0..3 {
            st.update(&qp).expect("update");
            // warm solves take the active-set start
            st.warm_start_next(k > 0);
            let r = st.solve(Some(Instant::now() + Duration::from_secs(10)));
            assert!(r.status.converged(), "{name}: {:?}", r.status);
        }
        let in_place = st.stats.in_place_updates;
        assert!(
            st.stats.as_solved > 0,
            "{name}: the active-set start was not taken"
        );
        st.update(&near).expect("update");
        assert_eq!(
            st.stats.in_place_updates,
            in_place + 1,
            "{name}: not in place"
        );
        st.warm_start_next(true);
        st.solve(Some(Instant::now() + Duration::from_secs(10)));
        let rescaled = st.stats.rows_rescaled;
        st.update(&rows).expect("update");
        assert_eq!(
            st.stats.in_place_updates,
            in_place + 2,
            "{name}: not in place"
        );
        assert!(
            st.stats.rows_rescaled > rescaled,
            "{name}: no row re-equilibrated"
        );
        st.solve(Some(Instant::now() + Duration::from_secs(10)));
        st.update(&far).expect("update");
        assert_eq!(st.stats.in_place_updates, in_place + 2, "{name}: in place");
        st.solve(Some(Instant::now() + Duration::from_secs(10)));
        let r = st.solve(Some(Instant::now()));
        assert!(r.status.has_iterate());
        let n = allocs() - before;
        assert_eq!(n, 0, "{name}: {n} heap allocations in update/solve");
    }
}
