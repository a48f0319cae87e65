//! MGF lexer: bytes to logical lines of tokens, each with the 1-based number of the physical
//! line it starts on (MGF-NOTES §1).
//!
//! * Physical lines end with LF, CR or CR LF.
//! * A backslash immediately before the end of a physical line joins the next one; the
//!   joined break counts as white space, so a token never spans two physical lines.
//! * Tokens are separated by runs of blanks, tabs, vertical tabs and form feeds.
//! * Comment lines (first token exactly `#`) are dropped here. `#foo` is kept: it is an
//!   unknown entity for the reader to warn about.
//! * Text only: a NUL byte, another control character or invalid UTF-8 outside a comment is
//!   an error ("not text"), and so is a logical line longer than [`MAX_LINE_BYTES`]; the lexer
//!   stops there without reading the rest of that line.
//!
//! The lexed file keeps the xf nesting precomputed ([`Lexed::close_of`]), so the reader can
//! replay the body of an array or skip to its end in O(1).

/// Longest logical line accepted, in bytes (16 MiB). The 1990s reference parser stopped at
/// 4096 characters and current Radiance at 64000; real converters write long `cspec` and `f`
/// lines, so this reader is generous but bounded.
pub const MAX_LINE_BYTES: usize = 16 << 20;

/// Why a file could not be lexed: a 1-based line number and a message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LexError {
    /// Line the problem is on (the first physical line of the logical line).
    pub line: u32,
    /// What is wrong.
    pub message: String,
}

/// One logical line: its first physical line and its tokens (a range of [`Lexed::tokens`]).
#[derive(Debug, Clone, Copy)]
struct LineRec {
    line: u32,
    first: u32,
    end: u32,
}

/// A lexed file: all non-comment logical lines, tokens as ranges into the text.
#[derive(Debug)]
pub struct Lexed {
    text: String,
    tokens: Vec<(u32, u32)>,
    lines: Vec<LineRec>,
    /// For an `xf` line with arguments: index of its matching bare `xf` (same file,
    /// properly nested); `NO_CLOSE` otherwise.
    close: Vec<u32>,
}

const NO_CLOSE: u32 = u32::MAX;

/// A borrowed logical line.
#[derive(Debug, Clone, Copy)]
pub struct Line<'a> {
    /// 1-based number of the first physical line.
    pub number: u32,
    lexed: &'a Lexed,
    first: u32,
    end: u32,
}

impl<'a> Line<'a> {
    /// Number of tokens (keyword included); at least 1.
    pub fn len(&self) -> usize {
        (self.end - self.first) as usize
    }

    /// Token `i` (0 = the keyword); `""` past the end.
    pub fn token(&self, i: usize) -> &'a str {
        let k = self.first as usize + i;
        if k >= self.end as usize {
            return "";
        }
        let (a, b) = self.lexed.tokens[k];
        &self.lexed.text[a as usize..b as usize]
    }

    /// The keyword (first token).
    pub fn keyword(&self) -> &'a str {
        self.token(0)
    }

    /// The arguments (all tokens after the keyword).
    pub fn args(&self) -> Vec<&'a str> {
        (1..self.len()).map(|i| self.token(i)).collect()
    }
}

impl Lexed {
    /// Number of logical (non-comment) lines.
    pub fn len(&self) -> usize {
        self.lines.len()
    }

    /// Logical line `i` (0-based). Precondition: `i < self.len()`.
    pub fn line(&self, i: usize) -> Line<'_> {
        let r = self.lines[i];
        Line {
            number: r.line,
            lexed: self,
            first: r.first,
            end: r.end,
        }
    }

    /// For an `xf` line with arguments at index `i`, the index of its matching bare `xf`
    /// in the same file; `None` when it is never closed (or `i` is not such a line).
    pub fn close_of(&self, i: usize) -> Option<usize> {
        match self.close.get(i) {
            Some(&c) if c != NO_CLOSE => Some(c as usize),
            _ => None,
        }
    }
}

fn is_blank(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | 0x0b | 0x0c)
}

/// Lexes a whole file.
///
/// # Errors
/// [`LexError`] for a NUL byte or control character, invalid UTF-8 outside comments, a
/// logical line longer than [`MAX_LINE_BYTES`], or a file of 4 GiB or more.
pub fn lex(bytes: Vec<u8>) -> Result<Lexed, LexError> {
    if u32::try_from(bytes.len()).is_err() {
        // Offsets are u32: at most u32::MAX bytes.
        return Err(LexError {
            line: 0,
            message: "file too large (4 GiB or more)".into(),
        });
    }
    // Invalid UTF-8 becomes U+FFFD, rejected below unless it sits in a comment. Splitting on
    // ASCII bytes always lands on character boundaries.
    let text = match String::from_utf8(bytes) {
        Ok(s) => s,
        Err(e) => String::from_utf8_lossy(e.as_bytes()).into_owned(),
    };
    let mut out = Lexed {
        text: String::new(),
        tokens: Vec::new(),
        lines: Vec::new(),
        close: Vec::new(),
    };
    let b = text.as_bytes();
    let n = b.len();
    let mut pos = 0usize;
    let mut physical: u32 = 1;
    let mut open_xf: Vec<u32> = Vec::new();
    while pos < n {
        // One logical line: physical lines joined by trailing backslashes
        let start_line = physical;
        let first_token = out.tokens.len();
        let mut logical_len = 0usize;
        let mut bad_control: Option<u8> = None;
        loop {
            // Scan one physical line, at most one byte past the length limit
            let budget = MAX_LINE_BYTES - logical_len;
            let limit = n.min(pos.saturating_add(budget + 1));
            let mut end = pos;
            while end < limit {
                let c = b[end];
                if c == b'\n' || c == b'\r' {
                    break;
                }
                if c < 0x20 && !is_blank(c) && bad_control.is_none() {
                    bad_control = Some(c);
                }
                end += 1;
            }
            logical_len += end - pos;
            if logical_len > MAX_LINE_BYTES {
                return Err(LexError {
                    line: start_line,
                    message: format!(
                        "line too long (more than {} MiB in one logical line)",
                        MAX_LINE_BYTES >> 20
                    ),
                });
            }
            let continued = end > pos && b[end - 1] == b'\\';
            let content_end = if continued { end - 1 } else { end };
            // Tokens of this physical line
            let mut k = pos;
            while k < content_end {
                while k < content_end && is_blank(b[k]) {
                    k += 1;
                }
                let s = k;
                while k < content_end && !is_blank(b[k]) {
                    k += 1;
                }
                if k > s {
                    out.tokens.push((s as u32, k as u32));
                }
            }
            // Line terminator
            pos = end;
            if pos < n && b[pos] == b'\r' {
                pos += 1;
                if pos < n && b[pos] == b'\n' {
                    pos += 1;
                }
            } else if pos < n && b[pos] == b'\n' {
                pos += 1;
            }
            physical = physical.saturating_add(1);
            if !continued || pos >= n {
                break;
            }
        }
        if out.tokens.len() == first_token {
            continue;
        }
        let (a, e) = out.tokens[first_token];
        let keyword = &text[a as usize..e as usize];
        if keyword == "#" {
            // Comment: drop it, whatever it contains
            out.tokens.truncate(first_token);
            continue;
        }
        if let Some(c) = bad_control {
            return Err(LexError {
                line: start_line,
                message: format!("not text: control character 0x{c:02x}"),
            });
        }
        if out.tokens[first_token..]
            .iter()
            .any(|&(s, e)| text[s as usize..e as usize].contains('\u{fffd}'))
        {
            return Err(LexError {
                line: start_line,
                message: "not text: invalid UTF-8".into(),
            });
        }
        // Record xf nesting
        let index = out.lines.len() as u32;
        out.close.push(NO_CLOSE);
        if keyword == "xf" {
            if out.tokens.len() - first_token > 1 {
                open_xf.push(index);
            } else if let Some(o) = open_xf.pop() {
                out.close[o as usize] = index;
            }
        }
        out.lines.push(LineRec {
            line: start_line,
            first: first_token as u32,
            end: out.tokens.len() as u32,
        });
    }
    out.text = text;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn toks(l: &Lexed, i: usize) -> Vec<String> {
        let line = l.line(i);
        (0..line.len()).map(|k| line.token(k).to_string()).collect()
    }

    #[test]
    fn continuation_line_endings_and_comments() {
        let src = b"# comment \\\n still comment\r\nv a = \r  p 1\t2 \\\r\n3\rf a b c\n#foo x\n";
        let l = lex(src.to_vec()).unwrap();
        assert_eq!(l.len(), 4);
        assert_eq!(toks(&l, 0), ["v", "a", "="]);
        assert_eq!(l.line(0).number, 3);
        assert_eq!(toks(&l, 1), ["p", "1", "2", "3"]);
        assert_eq!(l.line(1).number, 4);
        assert_eq!(toks(&l, 2), ["f", "a", "b", "c"]);
        assert_eq!(l.line(2).number, 6);
        assert_eq!(toks(&l, 3), ["#foo", "x"]);
    }

    #[test]
    fn xf_nesting_is_matched() {
        let l = lex(b"xf -t 1 0 0\nxf -a 2 -t 0 1 0\nxf\nxf\nxf\nxf -s 2\n".to_vec()).unwrap();
        assert_eq!(l.close_of(0), Some(3));
        assert_eq!(l.close_of(1), Some(2));
        assert_eq!(l.close_of(4), None);
        assert_eq!(l.close_of(5), None);
    }

    #[test]
    fn binary_and_long_lines_are_rejected() {
        let e = lex(b"v a =\n\0\x01\x02".to_vec()).unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.message.contains("not text"));
        let e = lex(b"p \xff\xfe 1 2\n".to_vec()).unwrap_err();
        assert!(e.message.contains("UTF-8"));
        assert!(lex(b"# \xff\xfe comment\n".to_vec()).is_ok());
        let mut big = b"f ".to_vec();
        big.resize(MAX_LINE_BYTES + 10, b'a');
        let e = lex(big).unwrap_err();
        assert!(e.message.contains("line too long"));
    }
}
