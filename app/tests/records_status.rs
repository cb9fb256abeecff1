//! `station records status` against the tests' real PostgreSQL server (started by `.ci/run`
//! over TLS with a CA of its own): it says whether the server is reached and how the
//! connection is secured; `--records` replaces the saved server; the lab's CA comes from the
//! settings' `records_ca`, and without it the refusal says what to set.

#[path = "../../records/tests/support/mod.rs"]
mod support;

use std::path::Path;
use std::process::Command;

use records::pg::address_setting;

/// `station records status`, its settings and data under `dir`, HOME there too (so no
/// `~/.postgresql/root.crt` of the machine's own takes part); stdout and stderr.
fn status(dir: &Path, records: Option<&str>) -> String {
    let mut c = Command::new(env!("CARGO_BIN_EXE_station"));
    c.env("HOME", dir)
        .arg("--config-dir")
        .arg(dir.join("config"))
        .arg("--data-dir")
        .arg(dir.join("data"));
    if let Some(r) = records {
        c.args(["--records", r]);
    }
    let out = c
        .args(["records", "status"])
        .output()
        .expect("station runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// The address without its TLS settings (`ssl…`).
fn without_tls_settings(url: &str) -> String {
    let (address, query) = url.split_once('?').unwrap_or((url, ""));
    let kept: Vec<&str> = query
        .split('&')
        .filter(|kv| !kv.is_empty() && !kv.starts_with("ssl"))
        .collect();
    if kept.is_empty() {
        address.to_string()
    } else {
        format!("{address}?{}", kept.join("&"))
    }
}

fn settings(dir: &Path, json: serde_json::Value) {
    std::fs::create_dir_all(dir.join("config")).unwrap();
    std::fs::write(dir.join("config/station.json"), json.to_string()).unwrap();
}

#[test]
fn records_status_says_whether_and_how_securely_the_server_is_reached() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    let url = support::fresh_database(&admin, "station_status");
    let ca = address_setting(&url, "sslrootcert")
        .expect("the tests' server URL names its CA")
        .to_string();
    let tmp = tempfile::tempdir().unwrap();

    let alone = status(tmp.path(), None);
    assert!(alone.contains("no records server set"), "{alone}");

    // --records: reached over TLS, verified.
    let verified = status(tmp.path(), Some(&url));
    assert!(verified.contains("reached as station"), "{verified}");
    assert!(
        verified.contains("certificate and name verified"),
        "{verified}"
    );
    assert!(
        !support::shows_password(&verified),
        "a password on screen: {verified}"
    );

    // A plain connection only where the address asks for one, and then in capitals.
    let plain = status(
        tmp.path(),
        Some(&format!("{}?sslmode=disable", without_tls_settings(&url))),
    );
    assert!(plain.contains("WITHOUT TLS"), "{plain}");

    // The saved server with no CA in its address: the lab's CA from `records_ca`.
    let bare = without_tls_settings(&url);
    settings(
        tmp.path(),
        serde_json::json!({ "records_server": bare, "records_ca": ca }),
    );
    let from_settings = status(tmp.path(), None);
    assert!(
        from_settings.contains("certificate and name verified"),
        "{from_settings}"
    );

    // Without it, verified TLS is still asked for (the default) and cannot be had: refused,
    // and the message says what to set; nothing of the station's is lost.
    settings(tmp.path(), serde_json::json!({ "records_server": bare }));
    let refused = status(tmp.path(), None);
    assert!(refused.contains("records_ca"), "{refused}");
    assert!(
        refused.contains("0 of this station's trials wait on this station"),
        "{refused}"
    );
}
