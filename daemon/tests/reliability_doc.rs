//! `docs/reliability.md` names the test behind each failure mode as `path/file.rs::name`:
//! every one must exist, so the page cannot drift from the suite.

use std::path::PathBuf;

#[test]
fn every_test_named_in_reliability_md_exists() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf();
    let doc = std::fs::read_to_string(root.join("docs/reliability.md")).unwrap();
    let mut named = 0;
    for cell in doc.split('`').skip(1).step_by(2) {
        let Some((file, name)) = cell.split_once(".rs::") else { continue };
        let path = root.join(format!("{file}.rs"));
        let text = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("docs/reliability.md names {cell}: {}: {e}", path.display()));
        assert!(
            name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                && text.contains(&format!("fn {name}(")),
            "docs/reliability.md names {cell}, but {} has no such test",
            path.display()
        );
        named += 1;
    }
    // Every table row (a failure mode) names at least one test.
    let rows = doc
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| failure mode") && !l.starts_with("| ---"))
        .collect::<Vec<_>>();
    for row in &rows {
        assert!(row.contains(".rs::"), "a failure mode without a test: {row}");
    }
    assert!(named >= rows.len() && rows.len() >= 10, "{named} tests for {} rows", rows.len());
}
