//! TLS to the lab's server, against the tests' real PostgreSQL server (which
//! `packaging/test-postgres.sh` starts with a CA and a server certificate it makes): the
//! right CA connects over TLS, verified; a wrong CA, a wrong host name, or an address that
//! names no CA are refused with the check that failed; so is a second real server that has no
//! TLS at all; a plain connection happens only where the address asks for one, and its status
//! line says so.

mod support;

use std::process::Command;

use records::db::Records;
use records::pg::address_setting;

/// The admin URL with `key=value` in place of its own setting of `key` (or added).
fn with(url: &str, key: &str, value: &str) -> String {
    let (address, query) = url.split_once('?').unwrap_or((url, ""));
    let mut pairs: Vec<String> = query
        .split('&')
        .filter(|kv| !kv.is_empty() && !kv.starts_with(&format!("{key}=")))
        .map(String::from)
        .collect();
    if !value.is_empty() {
        pairs.push(format!("{key}={value}"));
    }
    format!("{address}?{}", pairs.join("&"))
}

/// A CA of its own, which signed nothing the server has.
fn another_ca(dir: &std::path::Path) -> std::path::PathBuf {
    let ca = dir.join("other-ca.crt");
    let out = Command::new("openssl")
        .args([
            "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
        ])
        .args(["-subj", "/CN=another CA", "-keyout"])
        .arg(dir.join("other-ca.key"))
        .arg("-out")
        .arg(&ca)
        .output()
        .expect("openssl runs (packaging/setup.sh installs it)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    ca
}

#[test]
fn the_station_verifies_the_server_and_says_how_it_is_connected() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    assert_eq!(
        address_setting(&admin, "sslmode"),
        Some("verify-full"),
        "the tests' server is reached over verified TLS: {admin}"
    );
    let url = support::fresh_database(&admin, "lab_tls");

    // The right CA: TLS, the server's certificate and name verified; the server agrees.
    let server = Records::open_url(&url).unwrap();
    assert!(server.uses_tls());
    let words = server.security().unwrap();
    assert!(words.contains("certificate and name verified"), "{words}");
    let ssl = Command::new("psql")
        .args([
            url.as_str(),
            "-tA",
            "-c",
            "SELECT count(*) FROM pg_stat_ssl s JOIN pg_stat_activity a ON a.pid = s.pid \
             WHERE a.application_name = 'lapsim station' AND s.ssl",
        ])
        .output()
        .unwrap();
    assert!(
        ssl.status.success(),
        "{}",
        String::from_utf8_lossy(&ssl.stderr)
    );
    assert_eq!(String::from_utf8_lossy(&ssl.stdout).trim(), "1");
    drop(server);

    // Another CA: the certificate does not verify, and the message says so.
    let dir = tempfile::tempdir().unwrap();
    let other = another_ca(dir.path());
    let e = Records::open_url(&with(&url, "sslrootcert", other.to_str().unwrap()))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("certificate verify failed"), "{e}");
    assert!(!support::shows_password(&e), "a password in a message: {e}");

    // The right CA, another name for the host: the certificate is for 127.0.0.1 only.
    let by_name = url.replace("@127.0.0.1:", "@localhost:");
    let e = Records::open_url(&by_name).err().unwrap().to_string();
    assert!(e.contains("does not match host name"), "{e}");

    // An address that names no sslmode verifies too (the default): refused by name as well,
    // where sslmode=require would have connected.
    let no_mode = with(&by_name, "sslmode", "");
    assert_eq!(address_setting(&no_mode, "sslmode"), None);
    let e = Records::open_url(&no_mode).err().unwrap().to_string();
    assert!(e.contains("does not match host name"), "{e}");
    let unverified = Records::open_url(&with(&by_name, "sslmode", "require")).unwrap();
    assert!(unverified.uses_tls());
    let words = unverified.security().unwrap();
    assert!(words.contains("NOT verified (sslmode=require)"), "{words}");
    drop(unverified);

    // Plain only where the address asks for it, and the status line says so.
    let plain = Records::open_url(&with(&url, "sslmode", "disable")).unwrap();
    assert!(!plain.uses_tls());
    let words = plain.security().unwrap();
    assert!(words.contains("WITHOUT TLS (sslmode=disable)"), "{words}");
}

/// A second real server, without TLS, on a port of its own; stopped when dropped.
struct PlainServer(Vec<(&'static str, &'static str)>);

impl PlainServer {
    fn start() -> (PlainServer, String) {
        let env = vec![
            ("LAPSIM_TEST_PG_DIR", "/var/tmp/lapsim-test-pg-plain"),
            ("LAPSIM_TEST_PG_PORT", "55433"),
            ("LAPSIM_TEST_PG_TLS", "off"),
        ];
        let url = support::server_with("start", &env);
        (PlainServer(env), url)
    }
}

impl Drop for PlainServer {
    fn drop(&mut self) {
        support::server_with("stop", &self.0);
    }
}

#[test]
fn a_server_without_tls_is_refused_unless_the_address_asks_for_plain() {
    if support::admin_url().is_none() {
        return;
    }
    let (_server, plain_url) = PlainServer::start();
    assert_eq!(address_setting(&plain_url, "sslmode"), Some("disable"));
    // It is a real server: plain, where asked for, it answers.
    let plain = Records::open_url(&plain_url).unwrap();
    assert!(!plain.uses_tls());
    drop(plain);
    // The station's default (no sslmode) and an explicit verify-full both refuse it.
    for url in [
        with(&plain_url, "sslmode", ""),
        with(&plain_url, "sslmode", "verify-full"),
    ] {
        let e = Records::open_url(&url).err().unwrap().to_string();
        assert!(e.contains("does not support SSL"), "{url}: {e}");
        assert!(!support::shows_password(&e), "a password in a message: {e}");
    }
}
