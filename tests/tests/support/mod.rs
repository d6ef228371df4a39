//! What the integration tests that run Python share: the workspace root and the
//! interpreter scripts/test.sh prepares.

use std::path::PathBuf;

pub fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// The venv Python with iceoryx2, opencv-python-headless and PyYAML installed:
/// $ECOSELF_PYTHON, or the venv scripts/test.sh makes.
pub fn python() -> PathBuf {
    let p = std::env::var_os("ECOSELF_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join("target/py-venv/bin/python"));
    assert!(
        p.exists(),
        "{} not found: run scripts/test.sh (it creates target/py-venv with iceoryx2 0.10, \
         opencv-python-headless and PyYAML) or set ECOSELF_PYTHON to such a Python",
        p.display()
    );
    p
}
