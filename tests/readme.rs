//! The README's tables are the code's: the stream table and the fault matrix.

use cell_integration::{bin, workspace};

/// The README's text between `<!-- NAME:begin -->` and `<!-- NAME:end -->`.
fn section(name: &str) -> String {
    let readme = std::fs::read_to_string(workspace().join("README.md")).unwrap();
    let begin_marker = format!("<!-- {name}:begin -->\n");
    let begin = readme.find(&begin_marker).expect("begin marker") + begin_marker.len();
    let end = readme
        .find(&format!("<!-- {name}:end -->"))
        .expect("end marker");
    readme[begin..end].to_string()
}

#[test]
fn the_readme_table_equals_the_stream_table() {
    assert_eq!(
        section("streams"),
        shared_types::streams::markdown_table(),
        "paste the table `cell check` prints into README.md"
    );
}

#[test]
fn the_readme_lists_the_fault_matrix_the_campaign_injects() {
    let out = std::process::Command::new(bin("cell"))
        .args(["chaos", "--print-matrix"])
        .output()
        .unwrap();
    assert!(out.status.success());
    assert_eq!(
        section("chaos-matrix"),
        String::from_utf8(out.stdout).unwrap(),
        "paste what `cell chaos --print-matrix` prints into README.md"
    );
}
