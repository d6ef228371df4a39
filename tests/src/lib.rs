//! Workspace-level integration tests live in `tests/tests/`; `vcan` (feature `vcan`) runs
//! against a live SocketCAN stack inside the test VM (`vm/run-tests.sh`).
