//! What an interrupt (Ctrl-C, SIGINT) asks of a run: the first a controlled end, a later one
//! an exit at once.
//!
//! A second interrupt within [`SAME_REQUEST_WITHIN`] of the first is the same request. A
//! supervisor that signals a process group delivers it twice: `timeout` without
//! `--foreground` signals its child and then its whole group, and a process manager that
//! stops a group may do the same. The two arrive microseconds apart. A person pressing
//! Ctrl-C twice takes a tenth of a second or more between the presses.

use std::time::{Duration, Instant};

/// Interrupts closer together than this are one request.
pub const SAME_REQUEST_WITHIN: Duration = Duration::from_millis(50);

/// What an interrupt asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interrupt {
    /// The first: end the run in a controlled way (stop the arm, write what was recorded).
    End,
    /// The first again, delivered twice by whoever sent it: nothing more to do.
    Repeated,
    /// A later one: exit at once.
    Exit,
}

/// The interrupts a run has received so far.
#[derive(Debug, Default)]
pub struct Interrupts {
    first: Option<Instant>,
}

impl Interrupts {
    /// What the interrupt received at `now` asks for.
    pub fn on_interrupt(&mut self, now: Instant) -> Interrupt {
        match self.first {
            None => {
                self.first = Some(now);
                Interrupt::End
            }
            Some(first) if now.saturating_duration_since(first) < SAME_REQUEST_WITHIN => {
                Interrupt::Repeated
            }
            Some(_) => Interrupt::Exit,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_repeat_within_the_window_is_the_first_request_and_a_later_one_exits() {
        let t0 = Instant::now();
        let mut interrupts = Interrupts::default();
        assert_eq!(interrupts.on_interrupt(t0), Interrupt::End);
        assert_eq!(
            interrupts.on_interrupt(t0 + Duration::from_micros(30)),
            Interrupt::Repeated
        );
        assert_eq!(
            interrupts.on_interrupt(t0 + SAME_REQUEST_WITHIN / 2),
            Interrupt::Repeated
        );
        assert_eq!(
            interrupts.on_interrupt(t0 + Duration::from_millis(300)),
            Interrupt::Exit
        );
        // Exit stays the answer.
        assert_eq!(
            interrupts.on_interrupt(t0 + Duration::from_secs(2)),
            Interrupt::Exit
        );
    }
}
