//! A PostgreSQL connection through libpq, PostgreSQL's own client library (the `pq-sys`
//! bindings, maintained with Diesel). Only what the records need: connect with a timeout,
//! run a statement with text parameters, read text results. The one place in `records` with
//! `unsafe`: every pointer libpq hands out is owned by a value here and freed on drop.
//!
//! Why libpq and not the pure-Rust `postgres` crate: that crate's async stack (tokio,
//! futures-util with `sink`, rand with `default`) changes features that Bevy's dependency tree
//! shares, which rebuilds the whole engine; libpq adds no Rust dependency at all.

use std::ffi::{CStr, CString, c_char, c_int};
use std::time::Duration;

use pq_sys as ffi;

use crate::db::Value;

/// An open connection; closed on drop.
pub(crate) struct PgConnection {
    conn: *mut ffi::PGconn,
}

// SAFETY: a PGconn may move between threads as long as one thread uses it at a time, which
// `&mut self` on every call guarantees (libpq's documentation: "thread-safe ... as long as no
// two threads attempt to manipulate the same PGconn object at the same time").
unsafe impl Send for PgConnection {}

/// An error from the server or the connection, in libpq's words.
#[derive(Clone, Debug)]
pub(crate) struct PgError(pub(crate) String);

impl std::fmt::Display for PgError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

fn text(p: *const c_char) -> String {
    if p.is_null() {
        return String::new();
    }
    // SAFETY: libpq returns NUL-terminated strings that live as long as their owner, and we
    // copy before the owner goes.
    unsafe { CStr::from_ptr(p) }
        .to_string_lossy()
        .trim_end()
        .to_string()
}

impl PgConnection {
    /// Connects to `url` (a `postgres://` URL or a `key=value` string), giving up after
    /// `timeout`; a connection whose server stops answering fails its statement within about
    /// the same time instead of hanging (TCP user timeout and keepalives).
    pub(crate) fn connect(url: &str, timeout: Duration) -> Result<PgConnection, PgError> {
        let secs = timeout.as_secs().max(1).to_string();
        let millis = (timeout.as_millis().max(1000)).to_string();
        // TLS that verifies the server unless the address says otherwise (its own sslmode).
        let sslmode = if address_setting(url, "sslmode").is_some() {
            None
        } else {
            Some(("sslmode", DEFAULT_SSLMODE))
        };
        let pairs = [
            ("dbname", url),
            ("connect_timeout", secs.as_str()),
            ("tcp_user_timeout", millis.as_str()),
            ("keepalives", "1"),
            ("keepalives_idle", "5"),
            ("keepalives_interval", "2"),
            ("keepalives_count", "3"),
            ("application_name", "lapsim station"),
            // The server's notices ("already exists, skipping") are not the station's news.
            ("options", "-c client_min_messages=warning"),
        ];
        let owned: Vec<(CString, CString)> = pairs
            .iter()
            .chain(sslmode.iter())
            .map(|(k, v)| {
                Ok((
                    CString::new(*k).expect("no NUL in keywords"),
                    CString::new(*v)
                        .map_err(|_| PgError("the address holds a NUL character".into()))?,
                ))
            })
            .collect::<Result<_, PgError>>()?;
        let mut keys: Vec<*const c_char> = owned.iter().map(|(k, _)| k.as_ptr()).collect();
        let mut values: Vec<*const c_char> = owned.iter().map(|(_, v)| v.as_ptr()).collect();
        keys.push(std::ptr::null());
        values.push(std::ptr::null());
        // SAFETY: both arrays are NUL-terminated and outlive the call; expand_dbname = 1 lets
        // the first value be a whole URL, whose parts the later keywords do not override.
        let conn = unsafe { ffi::PQconnectdbParams(keys.as_ptr(), values.as_ptr(), 1) };
        if conn.is_null() {
            return Err(PgError("libpq could not allocate a connection".into()));
        }
        let connection = PgConnection { conn };
        // SAFETY: conn is a valid PGconn until drop.
        if unsafe { ffi::PQstatus(conn) } != ffi::ConnStatusType::CONNECTION_OK {
            return Err(connection.connection_error());
        }
        Ok(connection)
    }

    fn connection_error(&self) -> PgError {
        // SAFETY: valid PGconn; the message is copied.
        PgError(text(unsafe { ffi::PQerrorMessage(self.conn) }))
    }

    /// The password as the server stores it (SCRAM-SHA-256, made here by libpq as psql's
    /// `\password` does), so that `CREATE ROLE … PASSWORD` never carries it in clear to the
    /// server's log.
    pub(crate) fn encrypt_password(
        &mut self,
        user: &str,
        password: &str,
    ) -> Result<String, PgError> {
        let (user, password) = match (CString::new(user), CString::new(password)) {
            (Ok(u), Ok(p)) => (u, p),
            _ => {
                return Err(PgError(
                    "a login name or password holds a NUL character".into(),
                ));
            }
        };
        let algorithm = CString::new("scram-sha-256").expect("no NUL");
        // SAFETY: valid PGconn and NUL-terminated strings; the result is copied, then freed
        // with PQfreemem as libpq asks.
        unsafe {
            let p = ffi::PQencryptPasswordConn(
                self.conn,
                password.as_ptr(),
                user.as_ptr(),
                algorithm.as_ptr(),
            );
            if p.is_null() {
                return Err(self.connection_error());
            }
            let out = text(p);
            ffi::PQfreemem(p.cast());
            Ok(out)
        }
    }

    /// The TLS protocol the connection runs over (`TLSv1.3`), or `None` where it is plain.
    pub(crate) fn tls_protocol(&self) -> Option<String> {
        // SAFETY: valid PGconn.
        if unsafe { ffi::PQsslInUse(self.conn) } != 1 {
            return None;
        }
        let name = CString::new("protocol").expect("no NUL");
        // SAFETY: valid PGconn and NUL-terminated name; the result is copied.
        let protocol = text(unsafe { ffi::PQsslAttribute(self.conn, name.as_ptr()) });
        Some(if protocol.is_empty() {
            "TLS".into()
        } else {
            protocol
        })
    }

    /// Whether the connection is still good (after a failed statement it may not be).
    pub(crate) fn is_ok(&self) -> bool {
        // SAFETY: valid PGconn.
        unsafe { ffi::PQstatus(self.conn) == ffi::ConnStatusType::CONNECTION_OK }
    }

    /// Runs one statement with `$1…` parameters (text, `None` for NULL); the rows it returns
    /// and the count of rows it changed.
    pub(crate) fn execute(
        &mut self,
        sql: &str,
        params: &[Option<String>],
    ) -> Result<(Vec<Vec<Value>>, u64), PgError> {
        let command =
            CString::new(sql).map_err(|_| PgError("a statement holds a NUL character".into()))?;
        let owned: Vec<Option<CString>> = params
            .iter()
            .map(|p| {
                p.as_ref()
                    .map(|s| {
                        CString::new(s.as_str())
                            .map_err(|_| PgError("a value holds a NUL character".into()))
                    })
                    .transpose()
            })
            .collect::<Result<_, _>>()?;
        let pointers: Vec<*const c_char> = owned
            .iter()
            .map(|p| p.as_ref().map_or(std::ptr::null(), |c| c.as_ptr()))
            .collect();
        // SAFETY: valid PGconn; the parameter arrays hold `params.len()` entries that outlive
        // the call; text format for parameters and results (null lengths and formats).
        let res = unsafe {
            ffi::PQexecParams(
                self.conn,
                command.as_ptr(),
                pointers.len() as c_int,
                std::ptr::null(),
                pointers.as_ptr(),
                std::ptr::null(),
                std::ptr::null(),
                0,
            )
        };
        let result = PgResult(res);
        if res.is_null() {
            return Err(self.connection_error());
        }
        // SAFETY: res is a valid PGresult until `result` drops.
        let status = unsafe { ffi::PQresultStatus(res) };
        match status {
            ffi::ExecStatusType::PGRES_COMMAND_OK | ffi::ExecStatusType::PGRES_TUPLES_OK => {}
            _ => {
                // SAFETY: as above; the string is copied.
                let message = text(unsafe { ffi::PQresultErrorMessage(res) });
                return Err(if message.is_empty() {
                    self.connection_error()
                } else {
                    PgError(message)
                });
            }
        }
        Ok((result.rows(), result.changed()))
    }
}

impl Drop for PgConnection {
    fn drop(&mut self) {
        // SAFETY: conn came from PQconnectdbParams and is freed once.
        unsafe { ffi::PQfinish(self.conn) };
    }
}

struct PgResult(*mut ffi::PGresult);

impl PgResult {
    fn rows(&self) -> Vec<Vec<Value>> {
        // SAFETY (this function): self.0 is a valid PGresult; indices stay within
        // PQntuples × PQnfields; values are copied out.
        let (n, fields) = unsafe { (ffi::PQntuples(self.0), ffi::PQnfields(self.0)) };
        let types: Vec<u32> = (0..fields)
            .map(|f| unsafe { ffi::PQftype(self.0, f) })
            .collect();
        (0..n)
            .map(|row| {
                (0..fields)
                    .map(|f| {
                        if unsafe { ffi::PQgetisnull(self.0, row, f) } == 1 {
                            return Value::Null;
                        }
                        let v = text(unsafe { ffi::PQgetvalue(self.0, row, f) });
                        // Type OIDs from the server's pg_type: int2, int4, int8, bool; float4,
                        // float8, numeric; everything else as text.
                        match types[f as usize] {
                            20 | 21 | 23 => v.parse().map(Value::Int).unwrap_or(Value::Text(v)),
                            16 => Value::Int((v == "t") as i64),
                            700 | 701 | 1700 => {
                                v.parse().map(Value::Real).unwrap_or(Value::Text(v))
                            }
                            _ => Value::Text(v),
                        }
                    })
                    .collect()
            })
            .collect()
    }

    fn changed(&self) -> u64 {
        // SAFETY: valid PGresult; the string is copied.
        text(unsafe { ffi::PQcmdTuples(self.0) })
            .parse()
            .unwrap_or(0)
    }
}

impl Drop for PgResult {
    fn drop(&mut self) {
        if !self.0.is_null() {
            // SAFETY: freed once.
            unsafe { ffi::PQclear(self.0) };
        }
    }
}

/// How a server address that names no `sslmode` connects: TLS, the server's certificate
/// checked against the CA (`sslrootcert`, or libpq's `~/.postgresql/root.crt`) and its name
/// against the host's. A plain connection needs `sslmode=disable` in the address.
pub const DEFAULT_SSLMODE: &str = "verify-full";

/// The value of `key` in a server address (`postgres://…?key=value&…` or `key=value …`).
pub fn address_setting<'a>(url: &'a str, key: &str) -> Option<&'a str> {
    let pairs: Box<dyn Iterator<Item = &'a str>> = if url.contains("://") {
        Box::new(url.split_once('?')?.1.split('&'))
    } else {
        Box::new(url.split_whitespace())
    };
    pairs
        .filter_map(|kv| kv.split_once('='))
        .find(|(k, _)| *k == key)
        .map(|(_, v)| v)
}

/// The address with `key=value` added where it names no `key` (a lab's CA as `sslrootcert`).
pub fn with_address_setting(url: &str, key: &str, value: &str) -> String {
    if address_setting(url, key).is_some() {
        return url.to_string();
    }
    if url.contains("://") {
        let separator = if url.contains('?') { '&' } else { '?' };
        format!("{url}{separator}{key}={value}")
    } else {
        format!("{url} {key}={value}")
    }
}

/// How a connection to this address is secured, in words for a status line: the TLS
/// protocol in use (`None`: plain) and what the address asks of the server's certificate.
pub fn security_words(url: &str, tls: Option<&str>) -> String {
    let mode = address_setting(url, "sslmode").unwrap_or(DEFAULT_SSLMODE);
    match (tls, mode) {
        (Some(p), "verify-full") => format!("over {p}, the server's certificate and name verified"),
        (Some(p), "verify-ca") => {
            format!(
                "over {p}, the server's certificate verified but not its name (sslmode=verify-ca)"
            )
        }
        (Some(p), mode) => {
            format!(
                "over {p}, the server NOT verified (sslmode={mode}): anyone between could pose as it"
            )
        }
        (None, mode) => {
            format!("WITHOUT TLS (sslmode={mode}): names and scores cross the network readable")
        }
    }
}

/// The server an address names, however it is reached: the address without its password and
/// without its TLS settings (`ssl…`), so that turning TLS on or pointing at a new CA file
/// does not make a station think nothing of its own reached that server yet.
pub fn server_key(url: &str) -> String {
    let redacted = redact(url);
    let is_tls_setting = |kv: &str| kv.starts_with("ssl");
    if redacted.contains("://") {
        let Some((address, query)) = redacted.split_once('?') else {
            return redacted;
        };
        let kept: Vec<&str> = query.split('&').filter(|kv| !is_tls_setting(kv)).collect();
        if kept.is_empty() {
            address.to_string()
        } else {
            format!("{address}?{}", kept.join("&"))
        }
    } else {
        redacted
            .split_whitespace()
            .filter(|kv| !is_tls_setting(kv))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// The server address with another login (`postgres://name:password@host…`).
pub fn with_login(url: &str, name: &str, password: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return format!("{url} user={name} password={password}");
    };
    let host = rest.split_once('@').map_or(rest, |(_, h)| h);
    let encode = |s: &str| -> String {
        s.bytes()
            .map(|b| match b {
                b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => {
                    (b as char).to_string()
                }
                _ => format!("%{b:02X}"),
            })
            .collect()
    };
    format!("{scheme}://{}:{}@{host}", encode(name), encode(password))
}

/// The address with its password replaced by `***`, for messages and status lines.
pub fn redact(url: &str) -> String {
    // URL form: scheme://user:password@host…
    if let Some(scheme_end) = url.find("://") {
        let rest = &url[scheme_end + 3..];
        let authority_end = rest.find('/').unwrap_or(rest.len());
        if let Some(at) = rest[..authority_end].rfind('@')
            && let Some(colon) = rest[..at].find(':')
        {
            return format!(
                "{}{}:***{}",
                &url[..scheme_end + 3],
                &rest[..colon],
                &rest[at..]
            );
        }
        // A password in the query string.
        if let Some(q) = url.find("password=") {
            let end = url[q..].find('&').map_or(url.len(), |e| q + e);
            return format!("{}password=***{}", &url[..q], &url[end..]);
        }
        return url.to_string();
    }
    // key=value form.
    url.split_whitespace()
        .map(|kv| {
            if kv.starts_with("password=") {
                "password=***".to_string()
            } else {
                kv.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    #[test]
    fn address_settings_are_read_and_added_in_both_forms() {
        use super::{address_setting, with_address_setting};
        let url = "postgres://lab:pw@db.local:5432/records?sslmode=require&application_name=x";
        assert_eq!(address_setting(url, "sslmode"), Some("require"));
        assert_eq!(address_setting(url, "sslrootcert"), None);
        assert_eq!(address_setting("postgres://db/records", "sslmode"), None);
        assert_eq!(
            address_setting("host=db dbname=records sslmode=disable", "sslmode"),
            Some("disable")
        );
        assert_eq!(
            with_address_setting("postgres://db/records", "sslrootcert", "/etc/ca.crt"),
            "postgres://db/records?sslrootcert=/etc/ca.crt"
        );
        assert_eq!(
            with_address_setting(url, "sslrootcert", "/etc/ca.crt"),
            format!("{url}&sslrootcert=/etc/ca.crt")
        );
        assert_eq!(
            with_address_setting("host=db sslrootcert=/a.crt", "sslrootcert", "/b.crt"),
            "host=db sslrootcert=/a.crt"
        );
        assert_eq!(
            with_address_setting("host=db", "sslrootcert", "/b.crt"),
            "host=db sslrootcert=/b.crt"
        );
    }

    #[test]
    fn the_server_key_ignores_the_password_and_tls_settings() {
        use super::server_key;
        let plain = "postgres://lab:pw@db.local/records";
        assert_eq!(server_key(plain), "postgres://lab:***@db.local/records");
        assert_eq!(
            server_key(
                "postgres://lab:other@db.local/records?sslmode=verify-full&sslrootcert=/etc/ca.crt"
            ),
            server_key(plain)
        );
        assert_eq!(
            server_key("postgres://lab:pw@db.local/records?sslmode=require&application_name=x"),
            "postgres://lab:***@db.local/records?application_name=x"
        );
        assert_eq!(
            server_key("host=db user=lab password=pw sslmode=disable dbname=records"),
            "host=db user=lab password=*** dbname=records"
        );
        assert_ne!(
            server_key(plain),
            server_key("postgres://lab:pw@db2.local/records")
        );
    }

    #[test]
    fn passwords_never_reach_a_message() {
        assert_eq!(
            super::redact("postgres://lab:s3cret@db.local:5432/records"),
            "postgres://lab:***@db.local:5432/records"
        );
        assert_eq!(
            super::redact("postgresql://db.local/records?user=lab&password=s3cret&sslmode=require"),
            "postgresql://db.local/records?user=lab&password=***&sslmode=require"
        );
        assert_eq!(
            super::redact("host=db user=lab password=s3cret dbname=records"),
            "host=db user=lab password=*** dbname=records"
        );
        assert_eq!(
            super::redact("postgres://lab@db.local/records"),
            "postgres://lab@db.local/records"
        );
    }

    #[test]
    fn a_server_that_is_not_there_is_an_error_within_the_timeout() {
        let start = std::time::Instant::now();
        // Port 1 on the loopback: nothing listens, the refusal is immediate.
        let e = super::PgConnection::connect(
            "postgres://nobody:pw@127.0.0.1:1/none",
            std::time::Duration::from_secs(2),
        )
        .err()
        .expect("no server there");
        assert!(
            e.0.contains("127.0.0.1") || e.0.contains("refused"),
            "{}",
            e.0
        );
        assert!(start.elapsed() < std::time::Duration::from_secs(5));
    }
}
