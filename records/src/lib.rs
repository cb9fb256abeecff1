//! What instructors need beyond one session: the records database ([`db`]) and the study
//! mode's statistics ([`stats`], [`study`]).
//!
//! No Bevy, no burn: the station and the command line build on it.

pub mod courses;
pub mod cusum;
pub mod db;
pub mod erasure;
pub mod export;
pub mod lab;
pub mod pg;
pub mod roles;
pub mod stats;
pub mod study;
pub mod sync;
