//! Argument parsing and provenance shared by several subcommands.

use crate::kitti::ClassFilter;

/// The classes `--class` takes: the four SOT benchmark classes and their union.
pub const CLASS_CHOICES: [&str; 5] = ["Car", "Van", "Pedestrian", "Cyclist", "All"];

/// `--class`: only the benchmark's names, so a typo is an error listing them instead of an
/// empty evaluation.
pub fn parse_class(s: &str) -> Result<ClassFilter, String> {
    if !CLASS_CHOICES.contains(&s) {
        return Err(format!(
            "unknown class '{s}' (expected one of {})",
            CLASS_CHOICES.join(", ")
        ));
    }
    s.parse()
}

/// The command line as typed, each argument quoted when it needs it, so a saved result says how
/// to reproduce it.
pub fn command_line() -> String {
    std::env::args()
        .map(|a| {
            if a.is_empty() || a.contains(|c: char| c.is_whitespace() || c == '\'' || c == '"') {
                format!("'{}'", a.replace('\'', r"'\''"))
            } else {
                a
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kitti::ObjectClass;

    #[test]
    fn class_choices_parse_and_others_are_rejected_with_the_list() {
        assert_eq!(parse_class("Van"), Ok(ClassFilter::Only(ObjectClass::Van)));
        assert_eq!(parse_class("All"), Ok(ClassFilter::All));
        let err = parse_class("Truck").unwrap_err();
        assert!(err.contains("Truck") && err.contains("Pedestrian"), "{err}");
        assert!(parse_class("car").is_err());
    }
}
