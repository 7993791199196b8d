//! `graph_reader`: the g2o and GTSAM graph readers (`io::parse_graph`, which takes both
//! formats), then the dataset built from what they read and its factors.
//!
//! Invariants: no panic; every error names the file and a line that exists
//! (`fuzz.graph:<line>:` with 1 ≤ line ≤ the number of lines).

use sightline::io::dataset::Dataset;
use sightline::io::reader::parse_graph;

const FILE: &str = "fuzz.graph";

fn check_names_a_line(err: &dyn std::fmt::Display, lines: usize) {
    let text = err.to_string();
    let rest = text
        .strip_prefix(FILE)
        .and_then(|r| r.strip_prefix(':'))
        .unwrap_or_else(|| panic!("a reader error that does not name the file: {text}"));
    let line: usize = rest
        .split(':')
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("a reader error that does not name a line: {text}"));
    assert!(
        (1..=lines).contains(&line),
        "a reader error names line {line} of a {lines}-line file: {text}"
    );
}

/// The target.
pub fn graph_reader(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let lines = text.lines().count();
    let graph = match parse_graph(text, FILE) {
        Ok(g) => g,
        Err(e) => return check_names_a_line(&e, lines),
    };
    let ds = match Dataset::from_graph_file(graph) {
        Ok(d) => d,
        Err(e) => return check_names_a_line(&e, lines),
    };
    if let Err(e) = ds.factors() {
        check_names_a_line(&e, lines);
    }
}
