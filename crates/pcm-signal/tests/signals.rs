//! Real signals, sent with `kill` to a child process: this test binary run again as the child
//! (`child_process` below, selected by an environment variable), so the process that exits is
//! never the test runner itself.

use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

const MODE: &str = "PCM_SIGNAL_TEST_CHILD";
/// Far above what any step needs, even on a loaded machine; a stuck child is killed then.
const DEADLINE: Duration = Duration::from_secs(20);

/// The child: install, optionally hold the exit, report the stop, and (held) report the release.
#[test]
fn child_process() {
    let Ok(mode) = std::env::var(MODE) else {
        return; // run as a normal test: nothing to do
    };
    let stop = pcm_signal::install().unwrap();
    let hold = (mode == "hold").then(pcm_signal::hold_exit);
    println!("ready");
    let start = Instant::now();
    let wait = |done: &dyn Fn() -> bool| {
        while !done() {
            if start.elapsed() > DEADLINE {
                std::process::exit(99);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    wait(&|| stop.load(std::sync::atomic::Ordering::SeqCst));
    println!("stopped {}", pcm_signal::first_signal().unwrap());
    // Unheld, the next signal ends the process inside this wait.
    wait(&|| pcm_signal::signal_count() >= 2);
    if hold.is_none() {
        // The handler thread exits the process right after counting the signal.
        std::thread::sleep(Duration::from_secs(5));
        std::process::exit(98);
    }
    // Held: still alive after the second signal; "vent", release, exit with the status.
    std::thread::sleep(Duration::from_millis(200));
    println!("vented");
    drop(hold);
    std::process::exit(pcm_signal::exit_status().unwrap());
}

struct Kid {
    child: Child,
    lines: mpsc::Receiver<String>,
}

impl Drop for Kid {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn spawn(mode: &str) -> Kid {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_process",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(MODE, mode)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let out: ChildStdout = child.stdout.take().unwrap();
    let (tx, lines) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let kid = Kid { child, lines };
    kid.expect("ready");
    kid
}

impl Kid {
    fn expect(&self, prefix: &str) -> String {
        let end = Instant::now() + DEADLINE;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                // The harness prints "test child_process ... " before the first line.
                Ok(l) => match l.find(prefix) {
                    Some(i) => return l[i..].to_owned(),
                    None => continue,
                },
                Err(e) => panic!("no line {prefix:?} from the child: {e}"),
            }
        }
    }

    fn kill(&self, sig: &str) {
        let ok = Command::new("kill")
            .args(["-s", sig, &self.child.id().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -s {sig} failed");
    }

    fn status(&mut self) -> i32 {
        let end = Instant::now() + DEADLINE;
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s
                    .code()
                    .unwrap_or_else(|| panic!("killed by a signal: {s:?}"));
            }
            assert!(Instant::now() < end, "the child did not exit");
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

#[test]
fn a_second_signal_without_a_hold_exits_at_once_with_the_first_ones_status() {
    let mut kid = spawn("free");
    kid.kill("HUP");
    assert_eq!(
        kid.expect("stopped"),
        format!("stopped {}", pcm_signal::SIGHUP)
    );
    kid.kill("TERM");
    assert_eq!(kid.status(), 129);
}

#[test]
fn a_second_signal_while_held_waits_for_the_release() {
    let mut kid = spawn("hold");
    kid.kill("TERM");
    kid.expect("stopped");
    kid.kill("INT");
    kid.expect("vented");
    assert_eq!(kid.status(), 143);
}
