//! The trainer's progress bar: indicatif's with the `cli` feature; without it, none (the
//! evaluation lines it prints above the bar go to stderr when progress is asked for).

/// A progress bar over training steps.
pub(crate) struct Bar {
    #[cfg(feature = "cli")]
    bar: indicatif::ProgressBar,
    #[cfg(not(feature = "cli"))]
    visible: bool,
}

impl Bar {
    /// A bar of `total` steps at `position`, labelled `prefix`; hidden unless `visible`.
    pub(crate) fn new(visible: bool, total: u64, prefix: &str, position: u64) -> Bar {
        #[cfg(feature = "cli")]
        {
            let bar = if visible {
                let b = indicatif::ProgressBar::new(total);
                b.set_style(
                    indicatif::ProgressStyle::with_template(
                        "{spinner} train {prefix} [{bar:30}] {pos}/{len} steps {msg} (eta {eta})",
                    )
                    .expect("template")
                    .progress_chars("=> "),
                );
                b.set_prefix(prefix.to_string());
                b.set_position(position);
                b
            } else {
                indicatif::ProgressBar::hidden()
            };
            Bar { bar }
        }
        #[cfg(not(feature = "cli"))]
        {
            let _ = (total, prefix, position);
            Bar { visible }
        }
    }

    /// Moves the bar to step `pos`.
    pub(crate) fn set_position(&self, pos: u64) {
        #[cfg(feature = "cli")]
        self.bar.set_position(pos);
        #[cfg(not(feature = "cli"))]
        let _ = pos;
    }

    /// The text beside the bar.
    pub(crate) fn set_message(&self, msg: String) {
        #[cfg(feature = "cli")]
        self.bar.set_message(msg);
        #[cfg(not(feature = "cli"))]
        let _ = msg;
    }

    /// A line above the bar (stderr without the `cli` feature, when the bar is visible).
    pub(crate) fn println(&self, line: String) {
        #[cfg(feature = "cli")]
        self.bar.println(line);
        #[cfg(not(feature = "cli"))]
        if self.visible {
            eprintln!("{line}");
        }
    }

    /// Removes the bar.
    pub(crate) fn finish_and_clear(&self) {
        #[cfg(feature = "cli")]
        self.bar.finish_and_clear();
    }
}
