//! The Monte Carlo evaluation (issue 13): shards merge into exactly the bytes of the unsharded
//! run, any world re-runs alone from its seed, and a merge refuses shards that do not tile a run.

use sightline::evaluate::{
    Header, ReadReport, Report, Settings, ShardInfo, WorldSettings, evaluate_world, plan_merge,
    run_range, world_seed,
};
use sightline::perception::IdentificationMode;
use sightline::scenario::experiment::default_planner_params;

const SEED: u64 = 42;
const WORLDS: u64 = 5;

fn settings() -> Settings {
    Settings {
        world: WorldSettings {
            landmarks_min: 1,
            landmarks_max: 3,
            ..WorldSettings::default()
        },
        candidates: 6,
        planners: vec![IdentificationMode::Ideal, IdentificationMode::Viewpoint],
        planner: default_planner_params(),
    }
}

/// The report of worlds `shard` (all when `None`), with a fixed wall time so bytes compare.
fn report(shard: Option<ShardInfo>) -> Vec<u8> {
    let s = settings();
    let range = shard.map_or(0..WORLDS, |s| s.first_world..s.end_world);
    let header = Header {
        worlds: range.end - range.start,
        seed: SEED,
        settings: s.clone(),
        shard,
    };
    let mut out = Vec::new();
    let mut r = Report::begin(&mut out, &header).unwrap();
    run_range(&s, SEED, range, &|| {}, |w| r.world(&w)).unwrap();
    r.finish(3.0, 0.0).unwrap();
    out
}

fn merged(parts: &[Vec<u8>]) -> Vec<u8> {
    let reads: Vec<ReadReport> = parts
        .iter()
        .map(|p| ReadReport::parse(std::str::from_utf8(p).unwrap()).unwrap())
        .collect();
    let headers: Vec<Header> = reads.iter().map(|r| r.header.clone()).collect();
    let (header, order) = plan_merge(&headers).unwrap();
    let mut out = Vec::new();
    let mut r = Report::begin(&mut out, &header).unwrap();
    for i in order {
        for w in &reads[i].per_world {
            r.world(w).unwrap();
        }
    }
    r.finish(3.0, 0.0).unwrap();
    out
}

#[test]
fn shards_merge_into_the_unsharded_report_bit_for_bit() {
    let whole = report(None);
    let shards: Vec<Vec<u8>> = (0..3)
        .map(|i| report(Some(ShardInfo::new(i, 3, WORLDS).unwrap())))
        .collect();
    // Given in any order.
    let m = merged(&[shards[2].clone(), shards[0].clone(), shards[1].clone()]);
    assert_eq!(
        String::from_utf8(m).unwrap(),
        String::from_utf8(whole.clone()).unwrap()
    );

    // The report carries the keys, rates as fractions.
    let v: serde_json::Value = serde_json::from_slice(&whole).unwrap();
    for k in [
        "worlds",
        "seed",
        "planners",
        "decisive_fraction",
        "per_world",
        "wall_s",
    ] {
        assert!(v.get(k).is_some(), "no key {k}");
    }
    assert_eq!(v["worlds"], WORLDS);
    for p in ["ideal", "viewpoint"] {
        for k in [
            "accuracy",
            "regret_mean",
            "regret_p95",
            "prediction_error_median",
            "prediction_error_p95",
            "phantom_closure_rate",
            "accuracy_decisive",
        ] {
            assert!(v["planners"][p].get(k).is_some(), "{p} has no {k}");
        }
        let a = v["planners"][p]["accuracy"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&a));
    }
    let w0 = &v["per_world"][0];
    assert!(w0["candidates"][0]["family"].is_string());
    assert!(w0["candidates"][0]["predicted"]["viewpoint"]["sqrt_trace"].is_f64());
}

#[test]
fn a_world_reruns_alone_from_its_seed() {
    let s = settings();
    let mut from_run = None;
    run_range(&s, SEED, 1..2, &|| {}, |w| {
        from_run = Some(w);
        Ok(())
    })
    .unwrap();
    let from_run = from_run.unwrap();
    assert_eq!(from_run.world_seed, world_seed(SEED, 1));
    let alone = evaluate_world(1, from_run.world_seed, &s).unwrap();
    assert_eq!(alone, from_run);
    assert!(!alone.candidates.is_empty());
    // Reality and the planners saw the same candidates; realised costs are positive.
    for c in &alone.candidates {
        assert!(c.realised > 0.0 && c.realised.is_finite(), "{c:?}");
        assert_eq!(c.predicted.len(), 2);
    }
}

#[test]
fn a_merge_refuses_gaps_overlaps_and_other_runs() {
    let s = settings();
    let h = |i: u64, n: u64, seed: u64| Header {
        worlds: 0,
        seed,
        settings: s.clone(),
        shard: Some(ShardInfo::new(i, n, 10).unwrap()),
    };
    assert!(plan_merge(&[h(0, 2, 1), h(1, 2, 1)]).is_ok());
    let gap = plan_merge(&[h(0, 3, 1), h(2, 3, 1)])
        .unwrap_err()
        .to_string();
    assert!(gap.contains("missing"), "{gap}");
    let overlap = plan_merge(&[h(0, 2, 1), h(0, 2, 1), h(1, 2, 1)])
        .unwrap_err()
        .to_string();
    assert!(overlap.contains("two files"), "{overlap}");
    let other = plan_merge(&[h(0, 2, 1), h(1, 2, 2)])
        .unwrap_err()
        .to_string();
    assert!(other.contains("another run"), "{other}");
    assert!(ShardInfo::new(3, 3, 10).is_err());
}
