//! The README's stream table is the stream table.

use cell_integration::workspace;

#[test]
fn the_readme_table_equals_the_stream_table() {
    let readme = std::fs::read_to_string(workspace().join("README.md")).unwrap();
    let begin = readme
        .find("<!-- streams:begin -->\n")
        .expect("begin marker")
        + "<!-- streams:begin -->\n".len();
    let end = readme.find("<!-- streams:end -->").expect("end marker");
    assert_eq!(
        &readme[begin..end],
        shared_types::streams::markdown_table(),
        "paste the table `cell check` prints into README.md"
    );
}
