//! The offline commands do bounded work on runaway input (`teleop qp`, `kin`, `ellipsoid
//! --vertices`): a line longer than its cap is refused once the cap and a buffer's worth of
//! bytes are in, however long it is, and the error names the limit and the line. The input
//! is made on demand, so no test writes a large file.

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use teleop_host::cli::ellipsoid::{read_vertices, MAX_VERTEX_FILE_BYTES, MAX_VERTEX_LINE_BYTES};
use teleop_host::cli::kin::{self, KinArgs};
use teleop_host::cli::qp::{self, QpArgs};
use teleop_host::cli::robot::RobotModel;
use teleop_host::numbers::{BoundedLines, LineError};
use teleop_host::qp_run::with_large_stack;

/// What a `BufReader` may read ahead of what its user asked for.
const READ_AHEAD: u64 = 8 * 1024;

/// Bytes made as they are read: `head`, then `pattern` repeated for `body_len` bytes, then
/// `tail`. Counts the bytes it gave in `given`.
struct LazyInput {
    head: Vec<u8>,
    pattern: Vec<u8>,
    body_len: u64,
    tail: Vec<u8>,
    pos: u64,
    given: Arc<AtomicU64>,
}

impl LazyInput {
    fn new(head: &str, pattern: &str, body_len: u64, tail: &str) -> Self {
        LazyInput {
            head: head.into(),
            pattern: pattern.into(),
            body_len,
            tail: tail.into(),
            pos: 0,
            given: Arc::new(AtomicU64::new(0)),
        }
    }

    /// A line that would take `len` bytes (8 GB: more than this machine could hold).
    fn endless(pattern: &str) -> Self {
        Self::new("", pattern, 8 << 30, "")
    }

    fn byte_at(&self, p: u64) -> u8 {
        let head = self.head.len() as u64;
        if p < head {
            self.head[p as usize]
        } else if p - head < self.body_len {
            self.pattern[((p - head) % self.pattern.len() as u64) as usize]
        } else {
            self.tail[(p - head - self.body_len) as usize]
        }
    }
}

impl Read for LazyInput {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let total = self.head.len() as u64 + self.body_len + self.tail.len() as u64;
        let n = buf.len().min((total - self.pos) as usize);
        for (k, b) in buf[..n].iter_mut().enumerate() {
            *b = self.byte_at(self.pos + k as u64);
        }
        self.pos += n as u64;
        self.given.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
}

#[test]
fn a_runaway_line_is_refused_after_its_cap() {
    for (what, cap) in [
        ("teleop kin", kin::MAX_LINE_BYTES),
        ("teleop ellipsoid --vertices", MAX_VERTEX_LINE_BYTES),
        ("teleop qp", qp::MAX_LINE_BYTES),
    ] {
        let input = LazyInput::endless("0,");
        let given = input.given.clone();
        let mut lines = BoundedLines::new(BufReader::new(input), cap);
        let err = lines.next_line().unwrap().unwrap_err();
        assert!(
            matches!(err, LineError::TooLong { line: 1, cap: c } if c == cap),
            "{what}: {err}"
        );
        let read = given.load(Ordering::Relaxed);
        eprintln!("{what}: a line of 8 GiB refused after {read} bytes (cap {cap})");
        assert!(read <= cap as u64 + 1 + READ_AHEAD, "{what}: read {read}");
        assert!(err
            .to_string()
            .contains(&format!("longer than {cap} bytes")));
    }
}

#[test]
fn bounded_lines_keep_lines_up_to_the_cap_and_go_on_after_a_long_one() {
    let text = "1234\r\n12345\n123456789\nok\n1234";
    let mut lines = BoundedLines::new(text.as_bytes(), 5);
    let mut got = Vec::new();
    while let Some(line) = lines.next_line() {
        got.push(line.map(|(n, b)| (n, String::from_utf8(b).unwrap())));
    }
    assert_eq!(got.len(), 5);
    assert_eq!(got[0].as_ref().unwrap(), &(1, "1234".to_string()));
    assert_eq!(got[1].as_ref().unwrap(), &(2, "12345".to_string()));
    assert!(matches!(
        got[2],
        Err(LineError::TooLong { line: 3, cap: 5 })
    ));
    assert_eq!(got[3].as_ref().unwrap(), &(4, "ok".to_string()));
    assert_eq!(got[4].as_ref().unwrap(), &(5, "1234".to_string()));
}

#[test]
fn qp_refuses_a_gigabyte_line_after_reading_its_cap() {
    let input = LazyInput::new(
        r#"{"n":2,"m":0,"H":[1,0,0,1],"g":["#,
        "0,",
        8 << 30,
        "0]}\n",
    );
    let given = input.given.clone();
    let args = QpArgs {
        file: "lazy".into(),
        warm: false,
        repeat: 1,
        max_iterations: 100,
        reuse_matrices: false,
    };
    let err = with_large_stack(move || {
        qp::solve_lines(&args, BufReader::new(input), "lazy", Vec::new())
            .map(|_| ())
            .unwrap_err()
            .to_string()
    });
    let read = given.load(Ordering::Relaxed);
    eprintln!("teleop qp: 8 GiB line refused after {read} bytes: {err}");
    assert!(
        err.contains("lazy: line 1 is longer than")
            && err.contains(&qp::MAX_LINE_BYTES.to_string())
            && err.contains("n ≤ 144"),
        "{err}"
    );
    assert!(read <= qp::MAX_LINE_BYTES as u64 + 1 + READ_AHEAD, "{read}");
}

#[test]
fn kin_skips_a_runaway_line_and_reads_the_next() {
    let input = LazyInput::new("", "0 ", 64 << 20, "\n0 0 0 0 0 0\n");
    let mut out = Vec::new();
    let args = KinArgs {
        robot: RobotModel::Ur5,
    };
    let err = kin::run(&args, BufReader::new(input), &mut out).unwrap_err();
    assert!(err.to_string().contains("1 input line(s)"), "{err}");
    let text = String::from_utf8(out).unwrap();
    assert_eq!(text.lines().count(), 1, "{text}");
    assert!(text.contains("\"det_j\""), "{text}");
}

#[test]
fn vertex_files_stop_at_their_caps() {
    for (pattern, expected, most_read) in [
        (
            "0 0 0\n",
            "more than 64 vertices".to_string(),
            65 * 6 + READ_AHEAD,
        ),
        (
            "# a comment\n",
            format!("longer than {MAX_VERTEX_FILE_BYTES} bytes"),
            MAX_VERTEX_FILE_BYTES + 1 + READ_AHEAD,
        ),
        (
            "0,",
            format!("line 1 is longer than {MAX_VERTEX_LINE_BYTES} bytes"),
            MAX_VERTEX_LINE_BYTES as u64 + 1 + READ_AHEAD,
        ),
    ] {
        let input = LazyInput::endless(pattern);
        let given = input.given.clone();
        let err = format!("{:#}", read_vertices(input, "lazy.txt").unwrap_err());
        let read = given.load(Ordering::Relaxed);
        eprintln!("--vertices of endless {pattern:?}: refused after {read} bytes: {err}");
        assert!(
            err.starts_with("lazy.txt") && err.contains(&expected),
            "{err}"
        );
        assert!(read <= most_read, "{pattern:?}: read {read}");
    }
}

/// Peak resident memory of the largest child this process has waited for (bytes).
fn children_peak_rss_bytes() -> u64 {
    // SAFETY: getrusage only writes the struct it is given.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut usage) };
    assert_eq!(rc, 0);
    usage.ru_maxrss as u64 * 1024
}

/// Runs `teleop args` with `input` on stdin (written from a thread until the command stops
/// reading) and returns its exit code, stderr and how many bytes it took.
fn teleop_fed(args: &[&str], input: LazyInput) -> (Option<i32>, String, u64) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("teleop runs");
    let mut stdin = child.stdin.take().unwrap();
    let writer = std::thread::spawn(move || {
        let mut input = BufReader::with_capacity(1 << 16, input);
        let mut written = 0u64;
        loop {
            let chunk = input.fill_buf().unwrap();
            if chunk.is_empty() {
                break;
            }
            // A command that stops reading closes the pipe: the write then fails.
            if stdin.write_all(chunk).is_err() {
                break;
            }
            let n = chunk.len();
            written += n as u64;
            input.consume(n);
        }
        written
    });
    let out = child.wait_with_output().unwrap();
    let written = writer.join().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        written,
    )
}

/// The commands themselves, fed a 64 MiB line on stdin: before the bounds, `qp` took about
/// 1.1 GB to answer such a line and `kin` and `ellipsoid` about 330 MB.
#[test]
fn runaway_lines_cost_the_commands_little_memory() {
    const LINE: u64 = 64 << 20;
    let qp_input = LazyInput::new(r#"{"n":2,"m":0,"H":[1,0,0,1],"g":["#, "0,", LINE, "0]}\n");
    let (code, err, written) = teleop_fed(&["qp", "-"], qp_input);
    eprintln!("teleop qp -: took {written} bytes of a 64 MiB line: {err}");
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("line 1 is longer than"), "{err}");
    // What the pipe and the reader's buffer hold beyond the cap.
    assert!(
        written <= qp::MAX_LINE_BYTES as u64 + (1 << 20),
        "{written}"
    );

    let kin_input = LazyInput::new("", "0,", LINE, "\n0 0 0 0 0 0\n");
    let (code, err, _) = teleop_fed(&["kin"], kin_input);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains(&format!(
            "line 1 is longer than {} bytes",
            kin::MAX_LINE_BYTES
        )),
        "{err}"
    );

    let vertices = LazyInput::new("", "0,", LINE, "\n");
    let (code, err, written) = teleop_fed(&["ellipsoid", "--vertices", "/dev/stdin"], vertices);
    eprintln!("teleop ellipsoid --vertices: took {written} bytes of a 64 MiB line: {err}");
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("line 1 is longer than"), "{err}");

    let peak = children_peak_rss_bytes();
    eprintln!("peak memory of the three commands: {} MB", peak >> 20);
    assert!(peak < 48 << 20, "a command took {} MB", peak >> 20);
}
