//! The soak's memory attribution with a real heap figure: this test binary, like `sightline`,
//! counts its allocations (`stats_alloc`), and holds one test so nothing else allocates beside
//! it.

use std::path::Path;

use sightline::rig::soak::{self, Rss, SoakOptions};
use stats_alloc::{INSTRUMENTED_SYSTEM, StatsAlloc};

#[global_allocator]
static GLOBAL: &StatsAlloc<std::alloc::System> = &INSTRUMENTED_SYSTEM;

fn heap_mb() -> f64 {
    let s = GLOBAL.stats();
    (s.bytes_allocated - s.bytes_deallocated) as f64 / (1024.0 * 1024.0)
}

#[test]
fn growth_after_minute_10_is_split_into_the_map_and_the_rest_on_the_same_map() {
    let mut o = SoakOptions::new(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("sitl/worlds/one-landmark.toml"),
    );
    o.minutes = 13.0;
    let mut peak = 0.0;
    let r = soak::run(&o, &mut |which| match which {
        Rss::Heap => Some(heap_mb()),
        // No /proc here: a stand-in that grows, so that the RSS figures exist.
        Rss::Peak | Rss::Current => {
            peak += 1.0;
            Some(peak)
        }
    })
    .unwrap();
    assert_eq!(r.panics, 0);
    let g = r
        .memory_growth
        .expect("a 13-minute soak has growth figures");
    // The rerun to minute 10 flew the same map as the soak did by then.
    assert_eq!(g.keyframes_at_base.0, g.keyframes_at_base.1, "{g:?}");
    assert!(g.keyframes > 0 && g.keyframes_at_base.0 > 0, "{g:?}");
    let heap: Vec<f64> = r.heap_mb.iter().map(|m| m.1).collect();
    assert_eq!(heap.len(), 13);
    assert!(
        (g.heap_mb - (heap[12] - heap[9])).abs() < 1e-9,
        "{g:?} {heap:?}"
    );
    // The map grows with its keyframes; each part is what dropping it gave back.
    assert!(
        g.at_end.pipeline_mb > g.at_base.pipeline_mb && g.map_mb > 0.0,
        "{g:?}"
    );
    for h in [&g.at_base, &g.at_end] {
        let parts = h.sitl_mb + h.pipeline_mb + h.session_mb + h.other_flight_mb + h.rest_mb;
        assert!((parts - h.total_mb).abs() < 1e-9, "{h:?}");
        assert!(h.pipeline_mb > 0.0 && h.sitl_mb > 0.0, "{h:?}");
    }
    // Nothing but the map grows (measured: 0.0001 MB against 0.92 MB over minutes 10-13).
    assert!(g.non_map_mb.abs() < 0.05 * g.map_mb, "{g:?}");
}
