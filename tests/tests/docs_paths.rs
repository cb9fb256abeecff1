//! Every file of the repository that the README and the guides name (`docs/…`, `assets/…`,
//! with an extension) is in the repository: a newcomer who copies a command from them finds
//! the file it opens. CI runs this on a copy that holds only what git tracks (and untracked
//! files it does not ignore), so a generated file left out by a `.gitignore` fails here.

use std::path::{Path, PathBuf};

fn repository() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The paths under `docs/` or `assets/` that `text` names, with their line numbers.
fn named_paths(text: &str) -> Vec<(usize, String)> {
    let allowed = |c: char| c.is_ascii_alphanumeric() || "_./-".contains(c);
    let mut found = Vec::new();
    for (n, line) in text.lines().enumerate() {
        for prefix in ["docs/", "assets/"] {
            let mut from = 0;
            while let Some(at) = line[from..].find(prefix) {
                let start = from + at;
                from = start + prefix.len();
                // Part of a longer path (`../docs/`, `app/assets/`): not one of ours.
                if line[..start].chars().next_back().is_some_and(allowed) {
                    continue;
                }
                let path: String = line[start..].chars().take_while(|&c| allowed(c)).collect();
                let path = path.trim_end_matches('.');
                let has_extension = Path::new(path)
                    .extension()
                    .is_some_and(|e| (1..=5).contains(&e.len()));
                // Patterns and placeholders (`docs/results/*.md`, `…/<time>/`) stop early.
                let next = line[start + path.len()..].chars().next();
                if has_extension && !matches!(next, Some('*' | '<' | '{')) {
                    found.push((n + 1, path.to_string()));
                }
            }
        }
    }
    found
}

#[test]
fn every_file_the_readme_and_guides_name_is_in_the_repository() {
    let root = repository();
    let mut documents = vec![root.join("README.md"), root.join("ARCHITECTURE.md")];
    for entry in std::fs::read_dir(root.join("docs")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "md") {
            documents.push(path);
        }
    }
    let mut missing = Vec::new();
    let mut checked = 0;
    for doc in &documents {
        let text = std::fs::read_to_string(doc).unwrap();
        for (line, path) in named_paths(&text) {
            checked += 1;
            if !root.join(&path).exists() {
                missing.push(format!("{}:{line}: {path}", doc.display()));
            }
        }
    }
    assert!(
        checked > 20,
        "only {checked} paths found: the scan is broken"
    );
    assert!(
        missing.is_empty(),
        "named but absent:\n{}",
        missing.join("\n")
    );
}

#[test]
fn the_scan_finds_paths_and_leaves_patterns_and_longer_paths_alone() {
    let text = "run `station --workbench docs/results/a/fault.csv --diagnose`.\n\
                see ../docs/other.md and docs/results/*.md and docs/guide.md.";
    assert_eq!(
        named_paths(text),
        vec![
            (1, "docs/results/a/fault.csv".to_string()),
            (2, "docs/guide.md".to_string())
        ]
    );
}
