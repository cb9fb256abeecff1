//! Curricula in the records (`records::courses`), on both backends: a course stored, replaced
//! and deleted with its assignments; assignments to a trainee and to a group; a bad course or
//! an unknown one refused with nothing written; a station's sync copies the server's courses
//! into its file; an erased trainee's own assignment goes with them.

mod support;

use records::courses::{Assignee, Course, assign, course_book, delete_course, save_course};
use records::db::Records;

const PARTS: &[&str] = &[
    "time",
    "score",
    "overshoot",
    "movements",
    "idle",
    "path",
    "tremor",
];
const NOW: &str = "2026-12-23T12:00:00Z";

fn course(name: &str, second_gate: &str) -> Course {
    Course::from_toml(
        &format!(
            "name = \"{name}\"\n[[step]]\nname = \"learn set\"\ntasks = [\"learn\"]\ngate = [\"all\"]\n\
             [[step]]\nname = \"play set\"\ntasks = [\"play\"]\ngate = [\"{second_gate}\"]\n\
             [[step]]\nname = \"post-test\"\ntasks = [\"T1\", \"T9\"]\nphase = \"post_test\"\nattempts = 1\n"
        ),
        "test.toml",
        PARTS,
    )
    .unwrap()
}

fn exercise(db: &Records) {
    let basic = course("basic", "time");
    save_course(db, &basic, PARTS, NOW).unwrap();
    save_course(db, &course("fast track", "score"), PARTS, NOW).unwrap();
    // The same name again replaces it.
    let replaced = course("basic", "overshoot");
    save_course(db, &replaced, PARTS, NOW).unwrap();
    let book = course_book(db).unwrap();
    assert_eq!(
        book.courses
            .iter()
            .map(|c| c.name.as_str())
            .collect::<Vec<_>>(),
        ["basic", "fast track"]
    );
    assert_eq!(book.course("basic"), Some(&replaced));

    // A course that fails its check is not written, and neither is an assignment to a course
    // that is not there.
    let mut bad = course("broken", "time");
    bad.steps[1].gate.clear();
    let e = save_course(db, &bad, PARTS, NOW).unwrap_err().to_string();
    assert!(
        e.contains("step 2") && e.contains("gate without a metric"),
        "{e}"
    );
    let e = assign(db, &Assignee::Trainee("ana".into()), Some("nope"), NOW)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no course named `nope`"), "{e}");
    assert_eq!(course_book(db).unwrap().courses.len(), 2);
    assert!(course_book(db).unwrap().assignments.is_empty());

    assign(db, &Assignee::Group("station".into()), Some("basic"), NOW).unwrap();
    assign(
        db,
        &Assignee::Trainee("ana".into()),
        Some("fast track"),
        NOW,
    )
    .unwrap();
    assign(db, &Assignee::Trainee("ben".into()), Some("basic"), NOW).unwrap();
    // Assigned again: replaced, not doubled.
    assign(
        db,
        &Assignee::Trainee("ben".into()),
        Some("fast track"),
        NOW,
    )
    .unwrap();
    let book = course_book(db).unwrap();
    assert_eq!(book.assignments.len(), 3);
    assert_eq!(
        book.course_of("ana", Some("station")).unwrap().0.name,
        "fast track"
    );
    assert_eq!(book.course_of("ben", None).unwrap().0.name, "fast track");
    assert_eq!(
        book.course_of("cleo", Some("station")).unwrap().0.name,
        "basic"
    );
    assign(db, &Assignee::Trainee("ben".into()), None, NOW).unwrap();
    assert!(course_book(db).unwrap().course_of("ben", None).is_none());

    // Deleting a course takes its assignments with it.
    assert_eq!(delete_course(db, "fast track").unwrap(), 1);
    let book = course_book(db).unwrap();
    assert_eq!(book.courses.len(), 1);
    assert_eq!(
        book.assignments,
        [(Assignee::Group("station".into()), "basic".to_string())]
    );
    assert!(delete_course(db, "fast track").is_err());
}

#[test]
fn courses_in_a_stations_file() {
    let dir = tempfile::tempdir().unwrap();
    let db = Records::open(&dir.path().join("records.sqlite")).unwrap();
    exercise(&db);
}

#[test]
fn courses_on_the_labs_server_reach_a_stations_file_and_an_erasure() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    let url = support::fresh_database(&admin, "lab_courses");
    let server = Records::open_url(&url).unwrap();
    exercise(&server);
    assign(
        &server,
        &Assignee::Trainee("dana".into()),
        Some("basic"),
        NOW,
    )
    .unwrap();

    // A station's sync round brings the server's courses into its file, and a second round
    // with nothing new changes nothing.
    let dir = tempfile::tempdir().unwrap();
    let local = Records::open(&dir.path().join("records.sqlite")).unwrap();
    save_course(&local, &course("only here", "time"), PARTS, NOW).unwrap();
    records::sync::sync_round(&local, &server, "station-a", |_| {}).unwrap();
    assert_eq!(course_book(&local).unwrap(), course_book(&server).unwrap());
    records::sync::sync_round(&local, &server, "station-a", |_| {}).unwrap();
    assert_eq!(
        course_book(&local)
            .unwrap()
            .course_of("dana", None)
            .unwrap()
            .0
            .name,
        "basic"
    );

    // Erasing dana (the admin's, on a server set up for it) takes her own assignment from the server, and from the station next round.
    records::roles::init_server(&url).unwrap();
    records::erasure::erase(&url, "dana").unwrap();
    assert!(
        course_book(&server)
            .unwrap()
            .course_of("dana", None)
            .is_none()
    );
    records::sync::sync_round(&local, &server, "station-a", |_| {}).unwrap();
    assert!(
        course_book(&local)
            .unwrap()
            .course_of("dana", None)
            .is_none()
    );
    assert_eq!(course_book(&local).unwrap().assignments.len(), 1);
}
