//! The device link: the framed binary protocol of `PROTOCOL.md` ([`protocol`]), the device's
//! behaviour that the simulated rig runs ([`device`]), the host side behind the [`rig::Rig`]
//! trait with its serial and in-process transports ([`rig`]), and the simulated rig served
//! over a pseudo-terminal ([`pty`]).
//!
//! This crate knows the twin (the device simulates with it, and applies its safety limiter)
//! but nothing of calibration, cameras, plots, Bevy or learning.

pub mod device;
pub mod priority;
pub mod protocol;
pub mod pty;
pub mod rig;
