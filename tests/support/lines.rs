//! Reading a child's output in the root package's suites
//! (`#[path = "support/lines.rs"] mod lines;`).

/// The next line of `r` containing `needle`.
pub(crate) fn read_line_containing(r: &mut impl std::io::BufRead, needle: &str) -> String {
    let mut line = String::new();
    loop {
        line.clear();
        let n = r.read_line(&mut line).unwrap();
        assert!(n > 0, "stream ended before a line containing `{needle}`");
        if line.contains(needle) {
            return line;
        }
    }
}
