//! URScript lines for joint-speed streaming: formatting for the version a controller
//! reports, and parsing (the emulator's side).
//!
//! `speedj(qd, a, t)`: accelerate every joint to the speeds `qd` (rad/s) at `a` (rad/s²)
//! and keep them for `t` seconds; when the one-line program ends the controller stops the
//! arm (stopj at `a`), so a stream that stops arriving brings the arm to rest by itself.
//! The third argument changed meaning: up to CB3 3.2 it is `t_min`, the *minimum* time
//! before the function returns, and required; from 3.3 and on e-Series it is `t`, the time
//! before it returns, and optional. We always send it (valid on every version) and choose
//! it a little above the command period so the arm never stops between commands.
//! `stopj(a)`: decelerate every joint to rest at `a` (rad/s²).

use super::{ControllerVersion, WireError};
use teleop_core::types::Joints;

/// A joint-speed streaming command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ScriptCommand {
    /// `speedj(qd, a, t)`.
    Speedj {
        /// Target joint speeds (rad/s).
        qd: Joints,
        /// Acceleration (rad/s²).
        a: f64,
        /// Time (s) the command holds (`None` = until replaced, only ≥ 3.3).
        t: Option<f64>,
    },
    /// `stopj(a)`.
    Stopj {
        /// Deceleration (rad/s²).
        a: f64,
    },
}

/// Formats a command as one URScript line (with trailing newline) for `version`.
/// Rejects non-finite numbers (they would be a script error on the controller) and a
/// missing `t` on versions that require it.
pub fn format(cmd: &ScriptCommand, version: ControllerVersion) -> Result<String, WireError> {
    let bad = |field: &'static str| WireError::Malformed {
        field,
        detail: "non-finite or negative value".into(),
    };
    match cmd {
        ScriptCommand::Speedj { qd, a, t } => {
            if !qd.iter().all(|v| v.is_finite()) {
                return Err(bad("speedj qd"));
            }
            if !(a.is_finite() && *a > 0.0) {
                return Err(bad("speedj a"));
            }
            let v: Vec<String> = qd.iter().map(|x| format!("{x:.6}")).collect();
            match t {
                Some(t) if t.is_finite() && *t > 0.0 => {
                    Ok(format!("speedj([{}], {a:.4}, {t:.4})\n", v.join(",")))
                }
                Some(_) => Err(bad("speedj t")),
                None if requires_t_min(version) => Err(WireError::Malformed {
                    field: "speedj t",
                    detail: format!("controller {version} requires t_min").into(),
                }),
                None => Ok(format!("speedj([{}], {a:.4})\n", v.join(","))),
            }
        }
        ScriptCommand::Stopj { a } => {
            if !(a.is_finite() && *a > 0.0) {
                return Err(bad("stopj a"));
            }
            Ok(format!("stopj({a:.4})\n"))
        }
    }
}

/// Whether `speedj`'s third argument is the required `t_min` (CB2 and CB3 up to 3.2).
pub fn requires_t_min(version: ControllerVersion) -> bool {
    version.major < 3 || (version.major == 3 && version.minor < 3)
}

/// Why a script line was refused, worded as a controller reports it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ScriptError {
    /// Not valid URScript syntax.
    #[error("Compile error: syntax error on line 1: {0}")]
    Syntax(String),
    /// A function this controller (or emulator) does not execute.
    #[error("Compile error: name '{0}' is not defined")]
    Unknown(String),
    /// Wrong number or kind of arguments.
    #[error("Compile error: {0}")]
    Arguments(String),
}

/// Parses one script line (the emulator executes `speedj` and `stopj`). Blank lines and
/// comments give `Ok(None)`.
pub fn parse_line(
    line: &str,
    version: ControllerVersion,
) -> Result<Option<ScriptCommand>, ScriptError> {
    let line = line.trim();
    if line.is_empty() || line.starts_with('#') {
        return Ok(None);
    }
    let open = line
        .find('(')
        .ok_or_else(|| ScriptError::Syntax(line.into()))?;
    let name = line[..open].trim();
    if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
        return Err(ScriptError::Syntax(line.into()));
    }
    let close = line
        .rfind(')')
        .filter(|&c| c > open && line[c + 1..].trim().is_empty())
        .ok_or_else(|| ScriptError::Syntax(line.into()))?;
    let args = &line[open + 1..close];
    match name {
        "speedj" => {
            let lb = args
                .find('[')
                .ok_or_else(|| ScriptError::Arguments("speedj: qd must be a list".into()))?;
            let rb = args
                .find(']')
                .filter(|&r| r > lb)
                .ok_or_else(|| ScriptError::Syntax(line.into()))?;
            if !args[..lb].trim().is_empty() {
                return Err(ScriptError::Syntax(line.into()));
            }
            let qd: Vec<f64> = numbers(&args[lb + 1..rb], line)?;
            if qd.len() != 6 {
                return Err(ScriptError::Arguments(format!(
                    "speedj: qd has {} elements, expected 6",
                    qd.len()
                )));
            }
            let rest = args[rb + 1..].trim();
            let rest = rest.strip_prefix(',').unwrap_or(rest);
            let more = numbers(rest, line)?;
            let (a, t) = match more.as_slice() {
                [a, t] => (*a, Some(*t)),
                [a] if !requires_t_min(version) => (*a, None),
                _ => {
                    return Err(ScriptError::Arguments(format!(
                        "speedj takes (qd, a, {}) on {version}",
                        if requires_t_min(version) {
                            "t_min"
                        } else {
                            "[t]"
                        }
                    )))
                }
            };
            Ok(Some(ScriptCommand::Speedj {
                qd: Joints::from_row_slice(&qd),
                a,
                t,
            }))
        }
        "stopj" => match numbers(args, line)?.as_slice() {
            [a] => Ok(Some(ScriptCommand::Stopj { a: *a })),
            _ => Err(ScriptError::Arguments("stopj takes (a)".into())),
        },
        other => Err(ScriptError::Unknown(other.into())),
    }
}

fn numbers(s: &str, line: &str) -> Result<Vec<f64>, ScriptError> {
    if s.trim().is_empty() {
        return Ok(vec![]);
    }
    s.split(',')
        .map(|x| {
            let x = x.trim();
            // Accept `a=1.2` keyword style too.
            let x = x.rsplit('=').next().unwrap_or(x).trim();
            x.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| ScriptError::Syntax(line.into()))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn format_then_parse_round_trips_on_every_version() {
        let qd = Joints::from_row_slice(&[0.1, -0.2, 0.3, -0.4, 0.5, -0.6]);
        for v in [(1, 8), (3, 2), (3, 5), (5, 9)] {
            let v = ControllerVersion::new(v.0, v.1);
            let cmd = ScriptCommand::Speedj {
                qd,
                a: 5.0,
                t: Some(0.15),
            };
            let line = format(&cmd, v).unwrap();
            assert!(line.starts_with("speedj([0.100000,-0.200000"), "{line}");
            assert_eq!(parse_line(&line, v).unwrap(), Some(cmd));
            let s = format(&ScriptCommand::Stopj { a: 4.0 }, v).unwrap();
            assert_eq!(s, "stopj(4.0000)\n");
        }
    }

    #[test]
    fn t_min_is_required_before_3_3() {
        let cmd = ScriptCommand::Speedj {
            qd: Joints::zeros(),
            a: 1.0,
            t: None,
        };
        assert!(format(&cmd, ControllerVersion::new(1, 8)).is_err());
        assert!(format(&cmd, ControllerVersion::new(3, 2)).is_err());
        assert!(format(&cmd, ControllerVersion::new(5, 9)).is_ok());
        assert!(parse_line("speedj([0,0,0,0,0,0], 1.0)", ControllerVersion::new(1, 8)).is_err());
        assert!(parse_line("speedj([0,0,0,0,0,0], 1.0)", ControllerVersion::new(5, 9)).is_ok());
    }

    #[test]
    fn unknown_and_malformed_lines_are_refused_with_controller_wording() {
        let v = ControllerVersion::new(3, 2);
        assert_eq!(
            parse_line("movel(p[0,0,0,0,0,0])", v)
                .unwrap_err()
                .to_string(),
            "Compile error: name 'movel' is not defined"
        );
        assert!(matches!(
            parse_line("speedj([1,2,3], 1, 1)", v),
            Err(ScriptError::Arguments(_))
        ));
        assert!(matches!(
            parse_line("speedj([1,2,3,4,5,x], 1, 1)", v),
            Err(ScriptError::Syntax(_))
        ));
        assert!(parse_line("hello world", v).is_err());
        assert_eq!(parse_line("   ", v), Ok(None));
        assert!(format(&ScriptCommand::Stopj { a: f64::NAN }, v).is_err());
    }

    proptest! {
        #[test]
        fn parse_line_never_panics(s in ".{0,120}") {
            let _ = parse_line(&s, ControllerVersion::new(5, 9));
            let _ = parse_line(&s, ControllerVersion::new(1, 8));
        }
    }
}
