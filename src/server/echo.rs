//! What of a client's input a reply may echo: values cut to a few hundred
//! bytes, on a character boundary, with a note of their full length.
//!
//! Used wherever a message quotes what was sent (statuses, case names,
//! job errors, server ids); kept apart from [`super::status`] so that the
//! modules that build messages need not depend on the one that turns
//! errors into statuses.

use std::fmt::Write as _;

/// The most bytes of any one echoed value in a message or in `mpflow-field`.
pub const MAX_ECHO: usize = 200;
/// The most bytes of a status message.
pub const MAX_MESSAGE: usize = 768;

/// The longest prefix of `s` of at most `max` bytes that ends on a character boundary.
fn prefix(s: &str, max: usize) -> &str {
    if s.len() <= max {
        return s;
    }
    let mut end = max;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

/// `s` cut to at most `max` bytes (plus a marker saying how long it was).
pub fn truncate(s: &str, max: usize) -> String {
    if s.len() <= max {
        return s.to_string();
    }
    format!("{}...({} bytes)", prefix(s, max), s.len())
}

/// Shortens each run of non-blank text longer than [`MAX_ECHO`] bytes, then
/// the whole message to [`MAX_MESSAGE`] bytes.
pub fn cap_message(msg: &str) -> String {
    if msg.len() <= MAX_ECHO {
        return msg.to_string();
    }
    let mut out = String::with_capacity(msg.len().min(MAX_MESSAGE + 64));
    let mut rest = msg;
    while !rest.is_empty() && out.len() <= MAX_MESSAGE {
        let end = rest.find(char::is_whitespace).unwrap_or(rest.len());
        let (word, tail) = rest.split_at(end);
        if word.len() > MAX_ECHO {
            let _ = write!(out, "{}...({} bytes)", prefix(word, MAX_ECHO), word.len());
        } else {
            out.push_str(word);
        }
        let blank = tail.find(|c: char| !c.is_whitespace()).unwrap_or(tail.len());
        out.push_str(prefix(&tail[..blank], 8));
        rest = &tail[blank..];
    }
    if out.len() > MAX_MESSAGE || !rest.is_empty() {
        let total = msg.len();
        let mut cut = prefix(&out, MAX_MESSAGE - 40).to_string();
        let _ = write!(cut, "...(message of {total} bytes cut)");
        out = cut;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn echoes_are_capped_and_short_messages_kept() {
        let short = "mesh.cell = 0 is not allowed: expected 1e-5 <= cell <= 100";
        assert_eq!(cap_message(short), short);
        let key = "k".repeat(20_000);
        let msg = format!("override \"{key}=1\": unknown key {key:?}; known keys: a, b, c");
        let capped = cap_message(&msg);
        assert!(capped.len() <= MAX_MESSAGE + 40, "{}", capped.len());
        assert!(capped.starts_with("override \"kkk"));
        assert!(capped.contains("(20003 bytes)"), "{capped}");
        // Many short words are cut as a whole.
        let words = "word ".repeat(5000);
        let capped = cap_message(&words);
        assert!(capped.len() <= MAX_MESSAGE && capped.ends_with("(message of 25000 bytes cut)"), "{capped}");
        // Multi-byte text is cut on a character boundary.
        let e = "é".repeat(300);
        assert!(cap_message(&e).starts_with(&"é".repeat(100)));
    }
}
