//! The user-side tools on short live runs: the monitor under tmux, and a campaign of
//! two missions run case by case through `xargs -P`, the form a scheduler uses.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::support::*;

/// A private tmux server (its own socket), killed when dropped.
struct Tmux(String);

impl Tmux {
    fn cmd(&self) -> Command {
        let mut c = Command::new("tmux");
        c.args(["-L", &self.0]).env("TERM", "xterm-256color");
        c
    }

    fn screen(&self) -> String {
        let out = self
            .cmd()
            .args(["capture-pane", "-p", "-t", "mon"])
            .output()
            .expect("tmux capture-pane");
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn alive(&self) -> bool {
        self.cmd()
            .args(["has-session", "-t", "mon"])
            .output()
            .is_ok_and(|o| o.status.success())
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.cmd().arg("kill-server").output();
    }
}

/// The number after `label` on the screen.
fn count_after(screen: &str, label: &str) -> Option<u64> {
    let line = screen.lines().find(|l| l.contains(label))?;
    let rest = &line[line.find(label)? + label.len()..];
    rest.split_whitespace().next()?.parse().ok()
}

/// The monitor attaches to a running realtime run, shows its steps and the true output
/// error, quits on `q`, and the run's processes all end normally.
#[test]
fn monitor_under_tmux_shows_a_live_run_and_detaches() {
    ensure_binaries();
    let tmux_ok = Command::new("tmux")
        .arg("-V")
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(tmux_ok, "this test needs tmux (apt-get install tmux)");
    let out = temp_out("monitor");
    let sc = scenario_copy(
        "ball_plate_t1",
        &out,
        &[
            ("duration_s = 15.0", "duration_s = 4.0"),
            ("mode = \"lockstep\"", "mode = \"realtime\""),
        ],
    );
    let prefix = unique("monitor");
    let mut sup = supervise_env(&sc, &out, &prefix, &[("RT_SCHED", "0")]);
    wait_rows(&out.join("controller.csv"), 4, Duration::from_secs(60));
    let tmux = Tmux(prefix.replace(['/', '.'], "-"));
    let monitor = format!(
        "{} monitor --prefix {prefix} --scenario {} --duration-s 30",
        bin_dir().join("controller").display(),
        sc.display()
    );
    let st = tmux
        .cmd()
        .args([
            "new-session",
            "-d",
            "-s",
            "mon",
            "-x",
            "100",
            "-y",
            "32",
            &monitor,
        ])
        .status()
        .expect("tmux new-session");
    assert!(st.success(), "tmux new-session failed");
    let start = Instant::now();
    let mut screen = String::new();
    while start.elapsed() < Duration::from_secs(30) {
        screen = tmux.screen();
        if count_after(&screen, "received").is_some_and(|n| n > 10)
            && screen.contains("controller alive")
            && !screen.contains("|y - y_t|   —")
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(
        count_after(&screen, "received").is_some_and(|n| n > 10),
        "{screen}"
    );
    assert!(screen.contains(&format!("prefix {prefix}")), "{screen}");
    assert!(screen.contains("controller alive"), "{screen}");
    assert!(
        !screen.contains("|y - y_t|   —"),
        "no output error: {screen}"
    );
    assert!(screen.contains("p99"), "{screen}");
    let _ = tmux.cmd().args(["send-keys", "-t", "mon", "q"]).status();
    let start = Instant::now();
    while tmux.alive() && start.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        !tmux.alive(),
        "the monitor did not quit on q: {}",
        tmux.screen()
    );
    wait_limited(&mut sup, Duration::from_secs(60), "supervisor");
    let s = read_json(&out.join("summary.json"));
    for p in s["processes"].as_array().expect("processes") {
        assert_eq!(p["code"], 0, "{s:#}");
    }
}

fn campaign_sh(args: &[&str], dir: &Path) -> std::process::ExitStatus {
    Command::new("bash")
        .arg(repo().join("scripts/campaign.sh"))
        .args(args)
        .arg(dir)
        .arg("--no-build")
        .env("CARGO_TARGET_DIR", bin_dir().parent().expect("target dir"))
        .stderr(Stdio::null())
        .status()
        .expect("run scripts/campaign.sh")
}

/// Two 3-second missions, generated, run one case per `xargs -P` job and merged: both
/// leave a summary, neither arrives in 3 s, so both are listed with their replay command.
#[test]
fn campaign_runs_case_by_index_through_xargs_and_merges() {
    ensure_binaries();
    let dir = temp_out("campaign").join("c");
    let st = Command::new("bash")
        .arg(repo().join("scripts/campaign.sh"))
        .args([
            "generate",
            "--n",
            "2",
            "--seed",
            "5",
            "--duration-s",
            "3",
            "--no-build",
            "--out",
        ])
        .arg(&dir)
        .env("CARGO_TARGET_DIR", bin_dir().parent().expect("target dir"))
        .stderr(Stdio::null())
        .status()
        .expect("generate");
    assert!(st.success());
    let prefix = unique("campaign");
    let xargs = format!(
        "cut -f1 '{d}/cases.txt' | xargs -P 2 -I{{}} bash '{s}' run '{d}' --index {{}} --prefix-base '{prefix}' --no-build",
        d = dir.display(),
        s = repo().join("scripts/campaign.sh").display()
    );
    let st = Command::new("bash")
        .args(["-c", &xargs])
        .env("CARGO_TARGET_DIR", bin_dir().parent().expect("target dir"))
        .stderr(Stdio::null())
        .status()
        .expect("xargs");
    assert!(st.success(), "{xargs}");
    assert!(campaign_sh(&["merge"], &dir).success());
    let s = read_json(&dir.join("campaign.json"));
    assert_eq!(s["cases"], 2, "{s:#}");
    assert_eq!(s["completed"], 2, "{s:#}");
    assert_eq!(s["arrived"], 0, "{s:#}");
    let failures = s["failures"].as_array().expect("failures");
    assert_eq!(failures.len(), 2, "{s:#}");
    let replay = failures[1]["replay"].as_str().expect("replay");
    assert!(replay.ends_with("--index 1"), "{replay}");
    let csv = std::fs::read_to_string(dir.join("campaign.csv")).expect("campaign.csv");
    assert_eq!(csv.lines().count(), 3, "{csv}");
}
