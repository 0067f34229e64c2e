//! The binaries' progress bar: drawn on a terminal, hidden otherwise (logs and pipes get
//! only the binaries' own lines).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar of `len` steps counted in `unit` (e.g. "images"), on stderr when it is a terminal.
pub fn bar(len: usize, unit: &str) -> ProgressBar {
    if !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len as u64);
    let template = format!("[{{bar:30}}] {{pos}}/{{len}} {unit}, {{per_sec}}, eta {{eta}} {{msg}}");
    bar.set_style(
        ProgressStyle::with_template(&template)
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar
}
