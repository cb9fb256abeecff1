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

/// `station ARGS…` with its directories under `dir`; (success, stdout + stderr).
fn station(dir: &Path, args: &[&str], env: &[(&str, &str)]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_station"))
        .env("HOME", dir)
        .envs(env.iter().copied())
        .arg("--config-dir")
        .arg(dir.join("config"))
        .arg("--data-dir")
        .arg(dir.join("data"))
        .args(args)
        .output()
        .expect("station runs");
    (
        out.status.success(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    )
}

#[test]
fn the_admin_sets_a_lab_up_from_the_command_line() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    let url = support::fresh_database(&admin, "station_cli_roles");
    let tmp = tempfile::tempdir().unwrap();
    let (ok, said) = station(tmp.path(), &["records", "init-server", "--url", &url], &[]);
    assert!(ok, "{said}");
    assert!(
        said.contains("lapsim_station") && said.contains("schema"),
        "{said}"
    );
    assert!(!support::shows_password(&said), "{said}");

    let login = "lapsim_test_cli_station";
    let password = "a password for the cli";
    let (ok, said) = station(
        tmp.path(),
        &["records", "add-login", "--url", &url, "--station", login],
        &[("LAPSIM_NEW_PASSWORD", password)],
    );
    assert!(ok, "{said}");
    assert!(said.contains("ready as a station"), "{said}");
    assert!(!said.contains(password), "{said}");

    // The new login reaches the server, as its station.
    let station_url = records::pg::with_login(&url, login, password);
    let (ok, said) = station(
        tmp.path(),
        &["--records", &station_url, "records", "status"],
        &[],
    );
    assert!(ok, "{said}");
    assert!(said.contains("reached as station"), "{said}");

    // Erasure asks for confirmation, and only the admin may.
    let (ok, said) = station(
        tmp.path(),
        &["records", "erase", "--url", &url, "--trainee", "someone"],
        &[],
    );
    assert!(!ok && said.contains("--yes"), "{said}");
    let (ok, said) = station(
        tmp.path(),
        &[
            "records",
            "erase",
            "--url",
            &station_url,
            "--trainee",
            "someone",
            "--yes",
        ],
        &[],
    );
    assert!(!ok && said.contains("does not own"), "{said}");
    let (ok, said) = station(
        tmp.path(),
        &[
            "records",
            "erase",
            "--url",
            &url,
            "--trainee",
            "someone",
            "--yes",
        ],
        &[],
    );
    assert!(ok && said.contains("erased"), "{said}");
    records::roles::drop_login(&url, login).unwrap();
}
