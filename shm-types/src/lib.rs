//! shm-types (see `docs/architecture.md`).
