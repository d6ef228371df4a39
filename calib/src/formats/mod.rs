//! Interchange formats (`docs/formats.md`): parsing and writing of strings only; reading and
//! writing files is the caller's (calib does no I/O).

pub mod json;
pub mod samples_csv;
pub mod urdf;
