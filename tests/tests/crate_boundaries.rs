//! The crate boundaries of ARCHITECTURE.md, read from `cargo metadata`: what each crate
//! compiles (its normal and build dependencies, transitively) must not contain the crates
//! that belong to another job. A records-only tool must not build the serial link, the USB
//! camera or the fitting library; the learning code must not build the serial link.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::Command;

use serde_json::Value;

/// `(crate, what it must never compile)`. `cargo metadata` resolves features once for the
/// whole workspace, so an optional dependency another crate switches on (vision's `nokhwa`,
/// which the station enables) shows up under every crate that uses the same library; such
/// optional ones are checked per crate with `cargo tree -p CRATE` instead (see ARCHITECTURE.md).
const FORBIDDEN: &[(&str, &[&str])] = &[
    (
        "records",
        &[
            "serialport",
            "nix",
            "nokhwa",
            "levenberg-marquardt",
            "bevy",
            "burn",
        ],
    ),
    // The command line's own dependencies live in `train`, so the station never builds them.
    (
        "learning",
        &[
            "serialport",
            "nix",
            "bevy",
            "clap",
            "indicatif",
            "signal-hook",
            "plotters",
        ],
    ),
    ("train", &["serialport", "bevy"]),
    ("station", &["indicatif", "signal-hook"]),
    (
        "twin",
        &[
            "serialport",
            "nix",
            "nokhwa",
            "levenberg-marquardt",
            "plotters",
            "bevy",
            "burn",
        ],
    ),
    ("identify", &["serialport", "nix", "nokhwa", "bevy", "burn"]),
    (
        "link",
        &["nokhwa", "levenberg-marquardt", "plotters", "bevy", "burn"],
    ),
    (
        "vision",
        &["serialport", "levenberg-marquardt", "bevy", "burn"],
    ),
    (
        "plots",
        &[
            "serialport",
            "nix",
            "nokhwa",
            "levenberg-marquardt",
            "bevy",
            "burn",
        ],
    ),
    ("report", &["serialport", "nix", "nokhwa", "bevy", "burn"]),
    ("rig-cli", &["bevy", "burn"]),
];

fn metadata() -> Value {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new(env!("CARGO"))
        .args(["metadata", "--format-version", "1", "--locked"])
        .current_dir(&root)
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("cargo metadata prints JSON")
}

/// Package id → (name, ids of its normal and build dependencies).
fn graph(meta: &Value) -> BTreeMap<String, (String, Vec<String>)> {
    let names: BTreeMap<&str, &str> = meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["id"].as_str().unwrap(), p["name"].as_str().unwrap()))
        .collect();
    meta["resolve"]["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|node| {
            let id = node["id"].as_str().unwrap().to_string();
            let deps = node["deps"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|d| {
                    d["dep_kinds"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .any(|k| k["kind"].as_str() != Some("dev"))
                })
                .map(|d| d["pkg"].as_str().unwrap().to_string())
                .collect();
            (id.clone(), (names[id.as_str()].to_string(), deps))
        })
        .collect()
}

/// Every forbidden crate a workspace crate compiles, as `crate → path → forbidden` lines.
fn violations(meta: &Value) -> Vec<String> {
    let graph = graph(meta);
    let mut found = Vec::new();
    for (krate, forbidden) in FORBIDDEN {
        let (start, _) = graph
            .iter()
            .find(|(_, (name, _))| name == krate)
            .unwrap_or_else(|| panic!("no crate named {krate} in the workspace"));
        // Breadth-first, remembering how each crate was reached, so the message shows the path.
        let mut parent: BTreeMap<String, String> = BTreeMap::new();
        let mut seen = BTreeSet::from([start.clone()]);
        let mut queue = vec![start.clone()];
        while let Some(id) = queue.pop() {
            for dep in &graph[&id].1 {
                if seen.insert(dep.clone()) {
                    parent.insert(dep.clone(), id.clone());
                    queue.push(dep.clone());
                }
            }
        }
        for id in &seen {
            let name = &graph[id].0;
            if forbidden.contains(&name.as_str()) {
                let mut path = vec![name.clone()];
                let mut at = id;
                while let Some(p) = parent.get(at) {
                    path.push(graph[p].0.clone());
                    at = p;
                }
                path.reverse();
                found.push(format!("{krate} compiles {name}: {}", path.join(" → ")));
            }
        }
    }
    found
}

#[test]
fn each_crate_compiles_only_what_its_job_needs() {
    let v = violations(&metadata());
    assert!(v.is_empty(), "crate boundaries broken:\n{}", v.join("\n"));
}

#[test]
fn the_check_catches_serialport_added_to_records() {
    let mut meta = metadata();
    let serialport = meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "serialport")
        .expect("the workspace builds serialport (for the link)")["id"]
        .clone();
    let records = meta["resolve"]["nodes"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .find(|n| n["id"].as_str().unwrap().contains("/records#"))
        .expect("records is in the resolve graph");
    records["deps"]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!({
            "name": "serialport",
            "pkg": serialport,
            "dep_kinds": [{"kind": null, "target": null}],
        }));
    let v = violations(&meta);
    assert!(
        v.iter()
            .any(|line| line == "records compiles serialport: records → serialport"),
        "{v:?}"
    );
}
