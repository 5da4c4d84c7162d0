//! Text from other processes (instructions, subtask names, answers, details) on the terminal:
//! a control character in it would move the cursor, clear the screen or retitle the window,
//! so it is shown escaped (`\u{1b}`), the rest as is.

use std::borrow::Cow;

/// `text` with every control character escaped; borrowed when there is none.
pub fn printable(text: &str) -> Cow<'_, str> {
    if !text.chars().any(char::is_control) {
        return Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len() + 8);
    for c in text.chars() {
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    Cow::Owned(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_characters_are_escaped_and_the_rest_kept() {
        assert!(matches!(printable("pick the red cup"), Cow::Borrowed(_)));
        assert_eq!(
            printable("grasp\u{1b}[2J\u{1b}]0;pwned\u{7}\nnext ünïcode"),
            "grasp\\u{1b}[2J\\u{1b}]0;pwned\\u{7}\\nnext ünïcode"
        );
        assert_eq!(printable("\u{9b}31m"), "\\u{9b}31m");
    }
}
