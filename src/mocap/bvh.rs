//! BVH input: a byte scanner for the files real exporters write (any channel order, CRLF or
//! lone CR, a BOM, `mixamorig:` names, motion lines wrapped anywhere). Every problem comes back
//! as a typed [`BvhError`] with line and column; no input makes it panic, hang or allocate far
//! beyond its own size.
use super::skeleton::{Bvh, Channel, Joint, Motion, Skeleton, MAX_DEPTH};
use glam::Vec3;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// A joint has at most the six distinct BVH channels.
const MAX_CHANNELS: usize = 6;

/// What went wrong, for callers that branch on it (the message is in [`BvhError`]'s Display).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum BvhErrorKind {
    /// A keyword, brace or name where the grammar wants something else.
    UnexpectedToken,
    /// The input ends inside the hierarchy or the MOTION header.
    UnexpectedEnd,
    /// A token that should be a number (or a whole number) is not one.
    BadNumber,
    /// NaN, an infinity, or a value beyond the `f32` range.
    NonFinite,
    /// A CHANNELS entry that is none of the six BVH channel names.
    BadChannelName,
    /// The names on a CHANNELS line disagree with its count, or the count is above six.
    ChannelCountMismatch,
    /// The same channel twice on one CHANNELS line.
    DuplicateChannel,
    /// The motion data holds more or fewer values than frames × channels.
    FrameCountMismatch,
    /// A negative `Frame Time`.
    BadFrameTime,
    /// The input does not start with `HIERARCHY`.
    MissingHierarchy,
    /// The hierarchy ends and no `MOTION` section follows.
    MissingMotion,
    /// A joint name that is not valid UTF-8.
    InvalidUtf8,
    /// Two joints with the same name (lookups by name would silently take the first).
    DuplicateJointName,
    /// Joints nested deeper than [`MAX_DEPTH`].
    TooDeep,
}

impl BvhErrorKind {
    /// The phrase that opens the message; `None` where "expected …, found …" says it all.
    fn label(self) -> Option<&'static str> {
        use BvhErrorKind::*;
        Some(match self {
            UnexpectedToken | UnexpectedEnd => return None,
            BadNumber => "bad number",
            NonFinite => "non-finite value",
            BadChannelName => "bad channel name",
            ChannelCountMismatch => "channel count mismatch",
            DuplicateChannel => "duplicate channel",
            FrameCountMismatch => "frame count mismatch",
            BadFrameTime => "bad frame time",
            MissingHierarchy => "missing HIERARCHY",
            MissingMotion => "missing MOTION",
            InvalidUtf8 => "invalid UTF-8",
            DuplicateJointName => "duplicate joint name",
            TooDeep => "joints nested too deep",
        })
    }
}

/// A BVH parse error: its kind, where it is (1-based line and column; columns count
/// characters, a tab counting one), and what was expected and found there.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("line {line}, column {column}: {}", describe(*.kind, .expected, .found))]
pub struct BvhError {
    pub kind: BvhErrorKind,
    pub line: usize,
    pub column: usize,
    pub expected: Option<String>,
    /// What stands there, quoted (`'OFFSET'`), or `end of file`.
    pub found: Option<String>,
}

fn describe(kind: BvhErrorKind, expected: &Option<String>, found: &Option<String>) -> String {
    let detail = match (expected, found) {
        (Some(e), Some(f)) => format!("expected {e}, found {f}"),
        (Some(e), None) => format!("expected {e}"),
        (None, Some(f)) => f.clone(),
        (None, None) => String::new(),
    };
    match (kind.label(), detail.is_empty()) {
        (Some(l), true) => l.to_string(),
        (Some(l), false) => format!("{l}: {detail}"),
        (None, _) => detail,
    }
}

/// A failed [`read_bvh`], naming the file.
#[derive(Debug, thiserror::Error)]
pub enum BvhReadError {
    #[error("cannot read {}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    Parse { path: PathBuf, source: BvhError },
}

impl BvhReadError {
    pub fn path(&self) -> &Path {
        match self {
            BvhReadError::Io { path, .. } | BvhReadError::Parse { path, .. } => path,
        }
    }

    /// The parse error, when the file was read but is not valid BVH.
    pub fn parse_error(&self) -> Option<&BvhError> {
        match self {
            BvhReadError::Parse { source, .. } => Some(source),
            BvhReadError::Io { .. } => None,
        }
    }
}

/// A frame rate given by the user in place of a file's `Frame Time:`; finite, above 0 and
/// at most [`FrameRate::MAX`] by construction.
#[derive(Clone, Copy, Debug, PartialEq, PartialOrd)]
pub struct FrameRate(f64);

/// A frame rate that [`FrameRate::new`] refuses.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FrameRateError {
    #[error("frame rate {0:?} is not a number (frames per second, e.g. 30)")]
    NotANumber(String),
    #[error(
        "frame rate {0} fps is out of range: it must be finite, above 0 and at most {max} fps",
        max = FrameRate::MAX
    )]
    OutOfRange(f64),
}

impl FrameRate {
    /// The highest rate accepted: above any capture system's, so a larger number is a typo
    /// (a frame time given where a rate was meant, or an extra digit).
    pub const MAX: f64 = 10_000.0;

    pub fn new(fps: f64) -> Result<FrameRate, FrameRateError> {
        if fps.is_finite() && fps > 0.0 && fps <= Self::MAX {
            Ok(FrameRate(fps))
        } else {
            Err(FrameRateError::OutOfRange(fps))
        }
    }

    /// Frames per second.
    pub fn fps(self) -> f64 {
        self.0
    }

    /// Seconds per frame.
    pub fn frame_time(self) -> f64 {
        1.0 / self.0
    }
}

impl std::str::FromStr for FrameRate {
    type Err = FrameRateError;

    fn from_str(s: &str) -> Result<FrameRate, FrameRateError> {
        let fps: f64 = s
            .trim()
            .parse()
            .map_err(|_| FrameRateError::NotANumber(s.to_string()))?;
        FrameRate::new(fps)
    }
}

/// How [`read_bvh_with`] treats what real exporters get wrong. The default is strict, the
/// behaviour of [`read_bvh`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ReadOptions {
    /// Accept MOTION data whose frame count disagrees with `Frames:` (a truncated export,
    /// or a header written before the take was cut): keep every whole frame present, drop a
    /// trailing partial frame, and warn ([`BvhWarningKind::FrameCount`]). Off: an error.
    pub accept_frame_count: bool,
    /// Replaces the file's `Frame Time:` (warning when it differs from the file's).
    pub fps: Option<FrameRate>,
}

/// Something [`parse_bvh_with`] accepted only because its [`ReadOptions`] asked it to.
#[derive(Clone, Debug, PartialEq)]
pub struct BvhWarning {
    /// 1-based line of the header entry it concerns (`Frames:` or `Frame Time:`).
    pub line: usize,
    pub kind: BvhWarningKind,
}

#[derive(Clone, Debug, PartialEq)]
pub enum BvhWarningKind {
    /// `Frames:` disagrees with the MOTION data; `kept` whole frames were kept and the
    /// `values − kept × channels_per_frame` values of a partial frame at the end dropped.
    FrameCount {
        declared: usize,
        values: usize,
        channels_per_frame: usize,
        kept: usize,
    },
    /// The file's frame time (seconds) was replaced by the override's.
    FrameTime { declared: f64, used: f64 },
}

impl std::fmt::Display for BvhWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let line = self.line;
        match self.kind {
            BvhWarningKind::FrameCount {
                declared,
                values,
                channels_per_frame,
                kept,
            } => {
                let dropped = values - kept * channels_per_frame;
                write!(
                    f,
                    "line {line}: 'Frames: {declared}' declares {declared} frames, but the \
                     MOTION data holds {values} values at {channels_per_frame} channels per \
                     frame; kept the {kept} whole frames"
                )?;
                if dropped > 0 {
                    write!(
                        f,
                        " and dropped the {dropped} values of a partial last frame"
                    )?;
                }
                Ok(())
            }
            BvhWarningKind::FrameTime { declared, used } => {
                let rate = |t: f64| {
                    if t > 0.0 {
                        format!("{} fps", round_sig(1.0 / t))
                    } else {
                        "no rate".into()
                    }
                };
                write!(
                    f,
                    "line {line}: frame time {declared} s ({}) replaced by {} s ({}, as asked)",
                    rate(declared),
                    round_sig(used),
                    rate(used)
                )
            }
        }
    }
}

/// `x` to six significant digits, without trailing zeros (a rate or time for a message).
fn round_sig(x: f64) -> String {
    if !x.is_normal() {
        return x.to_string();
    }
    let digits = 5 - x.abs().log10().floor() as i64;
    let text = format!("{:.*}", digits.clamp(0, 12) as usize, x);
    if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        text
    }
}

/// A [`BvhWarning`] naming the file, from [`read_bvh_with`].
#[derive(Clone, Debug, PartialEq)]
pub struct ReadWarning {
    pub path: PathBuf,
    pub warning: BvhWarning,
}

impl std::fmt::Display for ReadWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.warning)
    }
}

/// Reads and parses the BVH file at `path`, strictly.
pub fn read_bvh(path: &Path) -> Result<Bvh, BvhReadError> {
    read_bvh_with(path, &ReadOptions::default()).map(|(bvh, _)| bvh)
}

/// Reads and parses the BVH file at `path` under `options`; the warnings say what the
/// options let through (none under the default options).
pub fn read_bvh_with(
    path: &Path,
    options: &ReadOptions,
) -> Result<(Bvh, Vec<ReadWarning>), BvhReadError> {
    let bytes = std::fs::read(path).map_err(|source| BvhReadError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let (bvh, warnings) =
        parse_bvh_with(&bytes, options).map_err(|source| BvhReadError::Parse {
            path: path.to_path_buf(),
            source,
        })?;
    let warnings = warnings
        .into_iter()
        .map(|warning| ReadWarning {
            path: path.to_path_buf(),
            warning,
        })
        .collect();
    Ok((bvh, warnings))
}

/// Parses BVH text. Line breaks may be LF, CRLF or lone CR; a UTF-8 BOM is skipped; keywords
/// and channel names match in any case; several ROOTs are accepted; the MOTION values are read
/// as one stream of numbers, so where lines break does not matter.
pub fn parse_bvh(bytes: &[u8]) -> Result<Bvh, BvhError> {
    parse_bvh_with(bytes, &ReadOptions::default()).map(|(bvh, _)| bvh)
}

/// [`parse_bvh`] under `options`, with a warning for each thing they let through.
pub fn parse_bvh_with(
    bytes: &[u8],
    options: &ReadOptions,
) -> Result<(Bvh, Vec<BvhWarning>), BvhError> {
    let start = if bytes.starts_with(BOM) { BOM.len() } else { 0 };
    let mut parser = Parser {
        src: bytes,
        lex: Lexer {
            src: bytes,
            pos: start,
        },
        joints: Vec::new(),
        names: HashMap::new(),
        channels: 0,
        options: *options,
        warnings: Vec::new(),
    };
    let bvh = parser.parse()?;
    Ok((bvh, parser.warnings))
}

const BOM: &[u8] = b"\xEF\xBB\xBF";

/// Whitespace separates every token; anything else (`:` included) belongs to one.
static SPACE: [bool; 256] = {
    let mut t = [false; 256];
    t[b' ' as usize] = true;
    t[b'\t' as usize] = true;
    t[b'\n' as usize] = true;
    t[b'\r' as usize] = true;
    t[0x0B] = true;
    t[0x0C] = true;
    t
};

#[inline(always)]
fn is_space(b: u8) -> bool {
    SPACE[b as usize]
}

#[derive(Clone, Copy)]
struct Token<'a> {
    text: &'a [u8],
    /// Byte offset of the token in the input.
    start: usize,
    /// A line break lies between the previous token and this one (names end at the line).
    after_line_break: bool,
}

impl Token<'_> {
    fn is(&self, keyword: &str) -> bool {
        self.text.eq_ignore_ascii_case(keyword.as_bytes())
    }

    fn end(&self) -> usize {
        self.start + self.text.len()
    }
}

/// Splits the hierarchy into tokens: runs of non-space bytes, with `{` and `}` always tokens
/// of their own (exporters differ on whether a brace shares a line with a name).
struct Lexer<'a> {
    src: &'a [u8],
    pos: usize,
}

impl<'a> Lexer<'a> {
    fn next(&mut self) -> Option<Token<'a>> {
        let src = self.src;
        let mut after_line_break = false;
        while let Some(&b) = src.get(self.pos) {
            if !is_space(b) {
                break;
            }
            after_line_break |= b == b'\n' || b == b'\r';
            self.pos += 1;
        }
        let start = self.pos;
        let first = *src.get(start)?;
        self.pos += 1;
        if first != b'{' && first != b'}' {
            while let Some(&b) = src.get(self.pos) {
                if is_space(b) || b == b'{' || b == b'}' {
                    break;
                }
                self.pos += 1;
            }
        }
        Some(Token {
            text: src.get(start..self.pos).unwrap_or_default(),
            start,
            after_line_break,
        })
    }

    fn peek(&mut self) -> Option<Token<'a>> {
        let saved = self.pos;
        let t = self.next();
        self.pos = saved;
        t
    }
}

/// `'text'` for a message: lossy UTF-8, control characters escaped, long tokens shortened.
fn quote(text: &[u8]) -> String {
    const MAX_CHARS: usize = 40;
    let s = String::from_utf8_lossy(text);
    let mut out = String::from("'");
    for (i, c) in s.chars().enumerate() {
        if i == MAX_CHARS {
            out.push('…');
            break;
        }
        out.extend(c.escape_debug());
    }
    out.push('\'');
    out
}

fn show(token: Option<Token>) -> String {
    match token {
        Some(t) => quote(t.text),
        None => "end of file".to_string(),
    }
}

/// 1-based line and column of byte `offset`. LF, CRLF and lone CR each end one line; the
/// column counts characters (UTF-8 continuation bytes do not start one).
fn line_col(src: &[u8], offset: usize) -> (usize, usize) {
    let before = src.get(..offset).unwrap_or(src);
    let mut line = 1;
    let mut line_start = 0;
    for (i, &b) in before.iter().enumerate() {
        let breaks = b == b'\n' || (b == b'\r' && src.get(i + 1) != Some(&b'\n'));
        if breaks {
            line += 1;
            line_start = i + 1;
        }
    }
    let mut line_text = before.get(line_start..).unwrap_or_default();
    if line_start == 0 {
        line_text = line_text.strip_prefix(BOM).unwrap_or(line_text);
    }
    let chars = line_text.iter().filter(|&&b| b & 0xC0 != 0x80).count();
    (line, chars + 1)
}

fn is_structural(t: &Token) -> bool {
    t.text == b"{"
        || t.text == b"}"
        || [
            "ROOT",
            "JOINT",
            "End",
            "OFFSET",
            "CHANNELS",
            "MOTION",
            "HIERARCHY",
        ]
        .iter()
        .any(|k| t.is(k))
}

fn channel_from(t: &Token) -> Option<Channel> {
    std::str::from_utf8(t.text)
        .ok()
        .and_then(Channel::from_bvh_name)
}

/// A whole number in plain digits (no sign: counts are never negative).
fn parse_count(text: &[u8]) -> Option<usize> {
    if text.is_empty() {
        return None;
    }
    text.iter().try_fold(0usize, |n, &b| {
        let d = b.wrapping_sub(b'0');
        if d > 9 {
            return None;
        }
        n.checked_mul(10)?.checked_add(d as usize)
    })
}

/// An `f32` as Rust spells it (`1`, `-2.5`, `.5`, `5.`, `3e-4`, `inf`, `NaN`); `None` when
/// the token is no number at all. Out-of-range values come back infinite. Bit-identical to
/// `str::parse::<f32>`, which takes every token [`fast_f32`] declines.
#[inline]
fn parse_f32(text: &[u8]) -> Option<f32> {
    match fast_f32(text) {
        Some(x) => Some(x),
        None => std::str::from_utf8(text).ok()?.parse().ok(),
    }
}

/// Powers of ten that `f64` holds exactly.
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// The common case of motion data, short decimals, without `str` validation or the general
/// algorithm; `None` means "ask `str::parse`", never "invalid".
///
/// Clinger's fast path: with a mantissa below 2^53 and |exponent| ≤ 22, one correctly
/// rounded `f64` multiply or divide gives the value rounded once. Rounding that `f64` to `f32`
/// again gives the correctly rounded `f32` unless the `f64` sits exactly halfway between two
/// `f32`s (rounding is monotonic and every `f32` midpoint is an `f64`), so those ties are
/// declined. Values reached here lie in 1e-22..1e38, all `f32`-normal.
#[inline]
fn fast_f32(text: &[u8]) -> Option<f32> {
    let (negative, body) = match text.first()? {
        b'-' => (true, text.get(1..)?),
        b'+' => (false, text.get(1..)?),
        _ => (false, text),
    };
    let mut mantissa = 0u64;
    let mut i = 0;
    let mut digits = decimal_digits(body, &mut i, &mut mantissa);
    let mut exponent = 0i32;
    if body.get(i) == Some(&b'.') {
        i += 1;
        let fraction = decimal_digits(body, &mut i, &mut mantissa);
        digits += fraction;
        exponent = -(fraction as i32);
    }
    // 19 digits always fit a u64, so the wrapping arithmetic above never wrapped.
    if digits == 0 || digits > 19 || mantissa > 1 << 53 {
        return None;
    }
    if let Some(b'e' | b'E') = body.get(i) {
        i += 1;
        let sign = match body.get(i) {
            Some(b'-') => {
                i += 1;
                -1
            }
            Some(b'+') => {
                i += 1;
                1
            }
            _ => 1,
        };
        let mut e = 0u64;
        // Four digits reach every exponent the fast path takes and keep `e` from wrapping.
        if !(1..=4).contains(&decimal_digits(body, &mut i, &mut e)) {
            return None;
        }
        exponent += sign * e as i32;
    }
    if i != body.len() {
        return None;
    }
    let m = mantissa as f64;
    let value = match exponent {
        0 => m,
        1..=22 => m * POW10[exponent as usize],
        -22..=-1 => m / POW10[exponent.unsigned_abs() as usize],
        _ => return None,
    };
    // The 29 bits an f64 significand has beyond an f32's: 100…0 is an f32 midpoint.
    const EXTRA: u64 = (1 << 29) - 1;
    if value.to_bits() & EXTRA == 1 << 28 {
        return None;
    }
    let x = value as f32;
    Some(if negative { -x } else { x })
}

/// Appends the run of ASCII digits at `text[*i..]` to `acc` (wrapping: callers bound the
/// count) and moves `*i` past it; returns how many digits there were.
#[inline(always)]
fn decimal_digits(text: &[u8], i: &mut usize, acc: &mut u64) -> usize {
    let start = *i;
    while let Some(d) = text
        .get(*i)
        .map(|b| b.wrapping_sub(b'0'))
        .filter(|&d| d <= 9)
    {
        *acc = acc.wrapping_mul(10).wrapping_add(u64::from(d));
        *i += 1;
    }
    *i - start
}

/// Joint currently open in the hierarchy, and how far its body has got.
struct Open {
    joint: usize,
    phase: Phase,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Just after `{`: OFFSET comes first.
    Offset,
    /// After OFFSET: CHANNELS may come (before any child, since data order depends on it).
    Channels,
    /// Children, End Site, or the closing `}`.
    Children,
}

struct Parser<'a> {
    src: &'a [u8],
    lex: Lexer<'a>,
    joints: Vec<Joint>,
    /// Name → byte offset of its first definition, for duplicate reports.
    names: HashMap<&'a [u8], usize>,
    /// Channels declared so far: the next joint's `first_channel`.
    channels: usize,
    options: ReadOptions,
    warnings: Vec<BvhWarning>,
}

impl<'a> Parser<'a> {
    fn error(
        &self,
        kind: BvhErrorKind,
        at: usize,
        expected: Option<String>,
        found: Option<String>,
    ) -> BvhError {
        let (line, column) = line_col(self.src, at);
        BvhError {
            kind,
            line,
            column,
            expected,
            found,
        }
    }

    /// The usual error: `expected` stood here, `token` did (or the input ended).
    fn unexpected(&self, token: Option<Token>, expected: impl Into<String>) -> BvhError {
        let (kind, at) = match token {
            Some(t) => (BvhErrorKind::UnexpectedToken, t.start),
            None => (BvhErrorKind::UnexpectedEnd, self.src.len()),
        };
        self.error(kind, at, Some(expected.into()), Some(show(token)))
    }

    fn parse(&mut self) -> Result<Bvh, BvhError> {
        match self.lex.next() {
            Some(t) if t.is("HIERARCHY") => {}
            other => {
                let at = other.map_or(self.src.len(), |t| t.start);
                return Err(self.error(
                    BvhErrorKind::MissingHierarchy,
                    at,
                    Some("'HIERARCHY'".into()),
                    Some(show(other)),
                ));
            }
        }
        loop {
            let token = self.lex.next();
            let has_root = !self.joints.is_empty();
            match token {
                Some(t) if t.is("ROOT") => self.parse_joint_tree()?,
                Some(t) if t.is("MOTION") && has_root => break,
                None if has_root => {
                    return Err(self.error(
                        BvhErrorKind::MissingMotion,
                        self.src.len(),
                        Some("'MOTION' after the hierarchy".into()),
                        Some(show(None)),
                    ))
                }
                _ if has_root => return Err(self.unexpected(token, "'ROOT' or 'MOTION'")),
                _ => return Err(self.unexpected(token, "'ROOT'")),
            }
        }
        let motion = self.parse_motion()?;
        Ok(Bvh {
            skeleton: Skeleton {
                joints: std::mem::take(&mut self.joints),
            },
            motion,
        })
    }

    /// One ROOT and everything below it, with an explicit stack so depth costs no recursion.
    fn parse_joint_tree(&mut self) -> Result<(), BvhError> {
        let root = self.open_joint(None)?;
        let mut stack = vec![Open {
            joint: root,
            phase: Phase::Offset,
        }];
        while let Some(top) = stack.last_mut() {
            let joint = top.joint;
            let phase = top.phase;
            let token = self.lex.next();
            let Some(t) = token else {
                return Err(self.unexpected(token, self.body_expectation(joint, phase)));
            };
            if phase == Phase::Offset {
                if !t.is("OFFSET") {
                    return Err(self.unexpected(token, "'OFFSET' after '{'"));
                }
                let offset = self.parse_vec3()?;
                if let Some(j) = self.joints.get_mut(joint) {
                    j.offset = offset;
                }
                top.phase = Phase::Channels;
            } else if t.is("CHANNELS") && phase == Phase::Channels {
                self.parse_channels(joint)?;
                top.phase = Phase::Children;
            } else if t.is("JOINT") {
                top.phase = Phase::Children;
                if stack.len() >= MAX_DEPTH {
                    return Err(self.error(
                        BvhErrorKind::TooDeep,
                        t.start,
                        Some(format!("at most {MAX_DEPTH} nested joints")),
                        Some(format!("a joint below {}", quote(self.name(joint)))),
                    ));
                }
                let child = self.open_joint(Some(joint))?;
                stack.push(Open {
                    joint: child,
                    phase: Phase::Offset,
                });
            } else if t.is("End") {
                top.phase = Phase::Children;
                self.parse_end_site(joint, t)?;
            } else if t.text == b"}" {
                stack.pop();
            } else {
                let mut expected = self.body_expectation(joint, phase);
                if t.is("CHANNELS") {
                    expected.push_str(" (CHANNELS comes once, before child joints and End Site)");
                }
                return Err(self.unexpected(token, expected));
            }
        }
        Ok(())
    }

    fn name(&self, joint: usize) -> &[u8] {
        self.joints.get(joint).map_or(&[], |j| j.name.as_bytes())
    }

    fn body_expectation(&self, joint: usize, phase: Phase) -> String {
        let what = match phase {
            Phase::Offset => "'OFFSET'",
            Phase::Channels => "'CHANNELS', 'JOINT', 'End Site' or '}'",
            Phase::Children => "'JOINT', 'End Site' or '}'",
        };
        format!("{what} in joint {}", quote(self.name(joint)))
    }

    /// After ROOT or JOINT: the name (the rest of the line, up to a brace) and the `{`.
    fn open_joint(&mut self, parent: Option<usize>) -> Result<usize, BvhError> {
        let mut span: Option<(usize, usize)> = None;
        loop {
            match self.lex.peek() {
                Some(t) if !t.after_line_break && t.text != b"{" && t.text != b"}" => {
                    self.lex.next();
                    span = Some((span.map_or(t.start, |s| s.0), t.end()));
                }
                _ => break,
            }
        }
        let Some((start, end)) = span else {
            let token = self.lex.peek();
            return Err(self.unexpected(token, "a joint name"));
        };
        let raw = self.src.get(start..end).unwrap_or_default();
        let name = match std::str::from_utf8(raw) {
            Ok(n) => n.to_string(),
            Err(e) => {
                return Err(self.error(
                    BvhErrorKind::InvalidUtf8,
                    start + e.valid_up_to(),
                    Some("a UTF-8 joint name".into()),
                    Some(quote(raw)),
                ))
            }
        };
        if let Some(&first) = self.names.get(raw) {
            let (line, column) = line_col(self.src, first);
            return Err(self.error(
                BvhErrorKind::DuplicateJointName,
                start,
                None,
                Some(format!(
                    "{} is already defined at line {line}, column {column}",
                    quote(raw)
                )),
            ));
        }
        let brace = self.lex.next();
        if brace.map(|t| t.text) != Some(b"{") {
            return Err(self.unexpected(brace, "'{' after joint name"));
        }
        self.names.insert(raw, start);
        self.joints.push(Joint {
            name,
            parent,
            offset: Vec3::ZERO,
            channels: Vec::new(),
            first_channel: self.channels,
            end_site: None,
        });
        Ok(self.joints.len() - 1)
    }

    /// The three numbers after OFFSET.
    fn parse_vec3(&mut self) -> Result<Vec3, BvhError> {
        let mut v = [0.0f32; 3];
        for (i, slot) in v.iter_mut().enumerate() {
            let token = self.lex.next();
            let Some(t) = token else {
                return Err(self.unexpected(token, format!("3 numbers after OFFSET (got {i})")));
            };
            *slot = self.number(t, "a number (OFFSET has 3)")?;
        }
        Ok(Vec3::from_array(v))
    }

    /// A finite `f32`, or the matching typed error at the token.
    fn number(&self, t: Token, expected: &str) -> Result<f32, BvhError> {
        match parse_f32(t.text) {
            Some(x) if x.is_finite() => Ok(x),
            Some(_) => Err(self.error(
                BvhErrorKind::NonFinite,
                t.start,
                Some("a finite number within the f32 range".into()),
                Some(quote(t.text)),
            )),
            None => Err(self.error(
                BvhErrorKind::BadNumber,
                t.start,
                Some(expected.into()),
                Some(quote(t.text)),
            )),
        }
    }

    fn parse_channels(&mut self, joint: usize) -> Result<(), BvhError> {
        let token = self.lex.next();
        let Some(count_token) = token else {
            return Err(self.unexpected(token, "a channel count after 'CHANNELS'"));
        };
        let Some(count) = parse_count(count_token.text) else {
            return Err(self.error(
                BvhErrorKind::BadNumber,
                count_token.start,
                Some("a channel count (a whole number) after 'CHANNELS'".into()),
                Some(quote(count_token.text)),
            ));
        };
        if count > MAX_CHANNELS {
            return Err(self.error(
                BvhErrorKind::ChannelCountMismatch,
                count_token.start,
                Some(format!("at most {MAX_CHANNELS} channels")),
                Some(count.to_string()),
            ));
        }
        let mut channels = Vec::with_capacity(count);
        while channels.len() < count {
            let token = self.lex.next();
            let Some(t) = token else {
                return Err(self.unexpected(token, format!("{count} channel names")));
            };
            match channel_from(&t) {
                Some(c) if channels.contains(&c) => {
                    return Err(self.error(
                        BvhErrorKind::DuplicateChannel,
                        t.start,
                        Some("each channel once per joint".into()),
                        Some(format!("{} twice", quote(t.text))),
                    ))
                }
                Some(c) => channels.push(c),
                None if is_structural(&t) => {
                    return Err(self.error(
                        BvhErrorKind::ChannelCountMismatch,
                        t.start,
                        Some(format!("{count} channel names after 'CHANNELS {count}'")),
                        Some(format!("{}, then {}", channels.len(), quote(t.text))),
                    ))
                }
                None => {
                    return Err(self.error(
                        BvhErrorKind::BadChannelName,
                        t.start,
                        Some(
                            "Xposition, Yposition, Zposition, Xrotation, Yrotation or Zrotation"
                                .into(),
                        ),
                        Some(quote(t.text)),
                    ))
                }
            }
        }
        if let Some(extra) = self.lex.peek().filter(|t| channel_from(t).is_some()) {
            return Err(self.error(
                BvhErrorKind::ChannelCountMismatch,
                extra.start,
                Some(format!("{count} channel names after 'CHANNELS {count}'")),
                Some(format!("another one, {}", quote(extra.text))),
            ));
        }
        self.channels += count;
        if let Some(j) = self.joints.get_mut(joint) {
            j.channels = channels;
        }
        Ok(())
    }

    /// `End Site { OFFSET x y z }`, at most once per joint.
    fn parse_end_site(&mut self, joint: usize, end: Token) -> Result<(), BvhError> {
        if self.joints.get(joint).is_some_and(|j| j.end_site.is_some()) {
            return Err(self.error(
                BvhErrorKind::UnexpectedToken,
                end.start,
                Some(format!(
                    "one End Site per joint, 'JOINT' or '}}' in joint {}",
                    quote(self.name(joint))
                )),
                Some("a second 'End Site'".into()),
            ));
        }
        let site = self.lex.next();
        if !site.is_some_and(|t| t.is("Site")) {
            return Err(self.unexpected(site, "'Site' after 'End'"));
        }
        let open = self.lex.next();
        if open.map(|t| t.text) != Some(b"{") {
            return Err(self.unexpected(open, "'{' after 'End Site'"));
        }
        let offset = self.lex.next();
        if !offset.is_some_and(|t| t.is("OFFSET")) {
            return Err(self.unexpected(offset, "'OFFSET' in End Site"));
        }
        let v = self.parse_vec3()?;
        let close = self.lex.next();
        if close.map(|t| t.text) != Some(b"}") {
            return Err(self.unexpected(close, "'}' closing End Site"));
        }
        if let Some(j) = self.joints.get_mut(joint) {
            j.end_site = Some(v);
        }
        Ok(())
    }

    /// The value after a label such as `Frame Time:`, however the colon is spaced
    /// (`Frames: 3`, `Frames:3`, `Frames :3`).
    fn labelled_value(&mut self, words: &[&str], what: &str) -> Result<Token<'a>, BvhError> {
        let label = format!("'{}:'", words.join(" "));
        let mut rest: Option<Token<'a>> = None;
        for (i, word) in words.iter().enumerate() {
            let token = self.lex.next();
            let Some(t) = token else {
                return Err(self.unexpected(token, label));
            };
            let n = word.len();
            let head_matches = t
                .text
                .get(..n)
                .is_some_and(|h| h.eq_ignore_ascii_case(word.as_bytes()));
            let tail = t.text.get(n..).unwrap_or_default();
            let last = i + 1 == words.len();
            if !head_matches || (!last && !tail.is_empty()) {
                return Err(self.unexpected(token, label));
            }
            if !last {
                continue;
            }
            if tail.is_empty() {
                let colon = self.lex.next();
                match colon {
                    Some(c) if c.text.first() == Some(&b':') => rest = Some(skip(c, 1)),
                    _ => return Err(self.unexpected(colon, label)),
                }
            } else if tail.first() == Some(&b':') {
                rest = Some(skip(t, n + 1));
            } else {
                return Err(self.unexpected(token, label));
            }
        }
        match rest.filter(|t| !t.text.is_empty()) {
            Some(value) => Ok(value),
            None => {
                let token = self.lex.next();
                token.ok_or_else(|| self.unexpected(None, format!("{what} after {label}")))
            }
        }
    }

    fn parse_motion(&mut self) -> Result<Motion, BvhError> {
        let frames_token = self.labelled_value(&["Frames"], "a frame count")?;
        let Some(num_frames) = parse_count(frames_token.text) else {
            return Err(self.error(
                BvhErrorKind::BadNumber,
                frames_token.start,
                Some("a frame count (a whole number)".into()),
                Some(quote(frames_token.text)),
            ));
        };
        let time_token = self.labelled_value(&["Frame", "Time"], "a frame time")?;
        let frame_time: f64 = match std::str::from_utf8(time_token.text)
            .ok()
            .and_then(|s| s.parse().ok())
        {
            Some(t) if f64::is_finite(t) && t >= 0.0 => t,
            Some(t) => {
                let kind = if f64::is_finite(t) {
                    BvhErrorKind::BadFrameTime
                } else {
                    BvhErrorKind::NonFinite
                };
                return Err(self.error(
                    kind,
                    time_token.start,
                    Some("a finite frame time ≥ 0 seconds".into()),
                    Some(quote(time_token.text)),
                ));
            }
            None => {
                return Err(self.error(
                    BvhErrorKind::BadNumber,
                    time_token.start,
                    Some("a frame time in seconds".into()),
                    Some(quote(time_token.text)),
                ))
            }
        };
        let per_frame = self.channels;
        let mut values =
            self.parse_values(num_frames, per_frame, frames_token, time_token.end())?;
        // Only the lenient reading gets here with a count other than the declared one.
        let mut kept = num_frames;
        if values.len() as u128 != num_frames as u128 * per_frame as u128 {
            kept = values.len() / per_frame.max(1);
            self.warnings.push(BvhWarning {
                line: line_col(self.src, frames_token.start).0,
                kind: BvhWarningKind::FrameCount {
                    declared: num_frames,
                    values: values.len(),
                    channels_per_frame: per_frame,
                    kept,
                },
            });
            values.truncate(kept * per_frame);
        }
        let mut used_time = frame_time;
        if let Some(rate) = self.options.fps {
            used_time = rate.frame_time();
            // A header that already says the rate (to its printed digits) is no news.
            if (frame_time * rate.fps() - 1.0).abs() > 1e-4 {
                self.warnings.push(BvhWarning {
                    line: line_col(self.src, time_token.start).0,
                    kind: BvhWarningKind::FrameTime {
                        declared: frame_time,
                        used: used_time,
                    },
                });
            }
        }
        Ok(Motion {
            frame_time: used_time,
            num_frames: kept,
            channels_per_frame: per_frame,
            values,
        })
    }

    /// The MOTION data: exactly frames × channels finite numbers, separated by any whitespace
    /// (with `accept_frame_count` and at least one channel, any number of them).
    fn parse_values(
        &mut self,
        frames: usize,
        per_frame: usize,
        frames_token: Token,
        header_end: usize,
    ) -> Result<Vec<f32>, BvhError> {
        let src = self.src;
        let wanted = frames as u128 * per_frame as u128;
        let mut pos = self.lex.pos;
        // The declared count is only a claim: reserve no more than the rest of the input
        // could hold (a value and its separator take at least two bytes).
        let room = (src.len().saturating_sub(pos) / 2 + 1) as u128;
        let mut values = Vec::with_capacity(wanted.min(room) as usize);
        let mut last_end = header_end;
        let lenient = self.options.accept_frame_count && per_frame > 0;
        loop {
            while pos < src.len() && is_space(src[pos]) {
                pos += 1;
            }
            if pos >= src.len() {
                break;
            }
            let start = pos;
            while pos < src.len() && !is_space(src[pos]) {
                pos += 1;
            }
            let text = &src[start..pos];
            if values.len() as u128 == wanted && !lenient {
                return Err(self.too_many_values(frames, per_frame, frames_token, start, text));
            }
            match parse_f32(text) {
                Some(x) if x.is_finite() => values.push(x),
                parsed => {
                    let (kind, expected) = match parsed {
                        Some(_) => (
                            BvhErrorKind::NonFinite,
                            "a finite number within the f32 range",
                        ),
                        None => (BvhErrorKind::BadNumber, "a number"),
                    };
                    return Err(self.error(
                        kind,
                        start,
                        Some(format!(
                            "{expected} (value {} of frame {})",
                            values.len() % per_frame.max(1) + 1,
                            values.len() / per_frame.max(1) + 1
                        )),
                        Some(quote(text)),
                    ));
                }
            }
            last_end = pos;
        }
        if values.len() as u128 != wanted && !lenient {
            let n = values.len();
            let found = match n.checked_div(per_frame) {
                Some(whole) => format!(
                    "{n} ({whole} whole frames and {} values)",
                    n - whole * per_frame
                ),
                None => n.to_string(),
            };
            return Err(self.error(
                BvhErrorKind::FrameCountMismatch,
                last_end,
                Some(self.declared(frames, per_frame, frames_token)),
                Some(found),
            ));
        }
        Ok(values)
    }

    fn declared(&self, frames: usize, per_frame: usize, frames_token: Token) -> String {
        let (line, _) = line_col(self.src, frames_token.start);
        let total = frames as u128 * per_frame as u128;
        format!("{frames} frames × {per_frame} channels = {total} values (declared on line {line})")
    }

    fn too_many_values(
        &self,
        frames: usize,
        per_frame: usize,
        frames_token: Token,
        at: usize,
        first_extra: &[u8],
    ) -> BvhError {
        let rest = self.src.get(at..).unwrap_or_default();
        let extra = rest
            .split(|&b| is_space(b))
            .filter(|t| !t.is_empty())
            .count();
        let total = frames as u128 * per_frame as u128;
        self.error(
            BvhErrorKind::FrameCountMismatch,
            at,
            Some(self.declared(frames, per_frame, frames_token)),
            Some(format!(
                "{} values; the first extra one is {}",
                total + extra as u128,
                quote(first_extra)
            )),
        )
    }
}

/// `token` without its first `n` bytes.
fn skip(token: Token, n: usize) -> Token {
    Token {
        text: token.text.get(n..).unwrap_or_default(),
        start: token.start + n.min(token.text.len()),
        after_line_break: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_col_counts_every_line_break_style_once() {
        let src = b"a\r\nb\rc\nd";
        assert_eq!(line_col(src, 0), (1, 1));
        assert_eq!(line_col(src, 3), (2, 1));
        assert_eq!(line_col(src, 5), (3, 1));
        assert_eq!(line_col(src, 7), (4, 1));
        // Two characters of two bytes each before 'x': column 3, not 5.
        assert_eq!(line_col("üöx".as_bytes(), 4), (1, 3));
        assert_eq!(line_col(b"\xEF\xBB\xBFab", 4), (1, 2));
    }

    #[test]
    fn lexer_splits_braces_and_keeps_colons() {
        let mut lex = Lexer {
            src: b"ROOT mixamorig:Hips{\n}x",
            pos: 0,
        };
        let mut texts = Vec::new();
        while let Some(t) = lex.next() {
            texts.push((
                String::from_utf8_lossy(t.text).into_owned(),
                t.after_line_break,
            ));
        }
        let expect = [
            ("ROOT", false),
            ("mixamorig:Hips", false),
            ("{", false),
            ("}", true),
            ("x", false),
        ];
        let expect: Vec<_> = expect.iter().map(|(s, b)| (s.to_string(), *b)).collect();
        assert_eq!(texts, expect);
    }

    /// `fast_f32` may decline anything, but what it accepts must be bit-identical to std.
    fn check_against_std(text: &str, accepted: &mut usize) {
        if let Some(fast) = fast_f32(text.as_bytes()) {
            *accepted += 1;
            match text.parse::<f32>() {
                Ok(reference) => assert_eq!(
                    fast.to_bits(),
                    reference.to_bits(),
                    "{text:?}: fast {fast:e}, std {reference:e}"
                ),
                Err(e) => panic!("{text:?}: fast path gave {fast}, std rejects it: {e}"),
            }
        }
        let std_result = text.parse::<f32>().ok().map(f32::to_bits);
        assert_eq!(
            parse_f32(text.as_bytes()).map(f32::to_bits),
            std_result,
            "{text:?}"
        );
    }

    #[test]
    fn fast_float_path_matches_std_parse_bit_for_bit() {
        let seed = 0x5EED_F10A7;
        let mut rng = crate::rng::Rng::new(seed);
        let mut accepted = 0;
        let mut tried = 0;
        // Every way our writer and common exporters print floats, over random bit patterns
        // (all magnitudes) and over motion-like magnitudes.
        for i in 0..120_000 {
            let x = if i % 2 == 0 {
                f32::from_bits(rng.next_u64() as u32)
            } else {
                rng.range_f32(-400.0, 400.0)
            };
            if !x.is_finite() {
                continue;
            }
            let d = rng.below(10);
            for text in [
                format!("{x}"),
                format!("{x:e}"),
                format!("{x:.d$}"),
                format!("{x:.d$E}"),
                format!("+{}", x.abs()),
            ] {
                tried += 1;
                check_against_std(&text, &mut accepted);
            }
        }
        assert!(
            accepted * 2 > tried,
            "fast path took only {accepted} of {tried}"
        );
        // Random digit strings: long mantissas, dots anywhere, exponents near the limits.
        for _ in 0..200_000 {
            let mut t = String::new();
            match rng.below(3) {
                0 => t.push('-'),
                1 => t.push('+'),
                _ => {}
            }
            let n = rng.below(22);
            let dot = rng.below(n + 2);
            for k in 0..n {
                if k == dot {
                    t.push('.');
                }
                t.push(char::from(b'0' + rng.below(10) as u8));
            }
            if rng.below(3) == 0 {
                t.push(if rng.below(2) == 0 { 'e' } else { 'E' });
                match rng.below(3) {
                    0 => t.push('-'),
                    1 => t.push('+'),
                    _ => {}
                }
                t.push_str(&rng.below(40).to_string());
            }
            check_against_std(&t, &mut accepted);
        }
        // f32 midpoints written with few digits (ties to even), and their neighbours.
        for t in [
            "16777217",
            "16777219",
            "-16777217",
            "1677721.7e1",
            "0.16777217e8",
            "33554434",
            "33554438",
            "16777217.000000001",
            "16777216.999999999",
            "9007199254740993",
            "3.4028235e38",
            "3.4028236e38",
            "1e38",
            "1e-22",
            "0",
            "-0",
            "0.",
            ".0",
            ".",
            "e5",
            "1e",
            "1e+",
            "--1",
            "1.2.3",
            "1e99999",
            "00000000000000000001",
            "inf",
            "NaN",
        ] {
            check_against_std(t, &mut accepted);
        }
        assert_eq!(fast_f32(b"16777217"), None, "an exact midpoint goes to std");
        assert_eq!(fast_f32(b"12.5"), Some(12.5));
        eprintln!("seed {seed:#x}: fast path accepted {accepted} numbers");
    }

    #[test]
    fn parse_count_rejects_signs_and_overflow() {
        assert_eq!(parse_count(b"0"), Some(0));
        assert_eq!(parse_count(b"120"), Some(120));
        assert_eq!(parse_count(b"-1"), None);
        assert_eq!(parse_count(b"+1"), None);
        assert_eq!(parse_count(b""), None);
        assert_eq!(parse_count(b"99999999999999999999999"), None);
    }
}
