//! What a test needs that the workspace does not build (the browser test's Chromium and
//! chromedriver: [`require`]; anything else: [`unavailable`]), and what the test does when it
//! is missing.
//!
//! In CI (`CI=true`; `.ci/run` sets it and installs the programs first) the test fails with a
//! clear message, so that CI never passes without having run it. On a user's machine the test
//! does not run and says so on standard error, with why and how to install what it needs: the
//! README's test command then passes on a fresh machine without a test pretending to have run.

use std::ffi::OsStr;
use std::io::Write as _;
use std::path::PathBuf;

/// Whether the value of the environment variable `CI` marks a CI run: exactly `true`, as
/// `.ci/run`, GitHub Actions and GitLab CI set it.
pub fn in_ci(value: Option<&OsStr>) -> bool {
    value == Some(OsStr::new("true"))
}

/// `program` in one of the directories of `path` (a `PATH` value), if it is there.
pub fn find_in(program: &str, path: Option<&OsStr>) -> Option<PathBuf> {
    std::env::split_paths(path?)
        .filter(|dir| !dir.as_os_str().is_empty())
        .map(|dir| dir.join(program))
        .find(|p| p.is_file())
}

/// What a test does when something it needs is not here.
#[derive(Debug, PartialEq, Eq)]
pub enum Unavailable {
    /// On a user's machine: the notice that the test did not run.
    Skip(String),
    /// In CI: the failure.
    Fail(String),
}

/// What `test` does when what it needs is not here (`why`), in CI (`ci`) or not; `install`
/// says how to get it.
pub fn unavailable_verdict(test: &str, why: &str, ci: bool, install: &str) -> Unavailable {
    if ci {
        Unavailable::Fail(format!(
            "{test}: {why}, and CI=true requires this test to run: install with `{install}`"
        ))
    } else {
        Unavailable::Skip(format!(
            "NOT RUN: {test}: {why}; install with `{install}` to run it \
             (with CI=true this fails the test)"
        ))
    }
}

/// The paths of the programs `test` needs, given what was `found` of each (in the order
/// asked for), or what the test does without them.
pub fn decide(
    test: &str,
    found: Vec<(&str, Option<PathBuf>)>,
    ci: bool,
    install: &str,
) -> Result<Vec<PathBuf>, Unavailable> {
    let missing: Vec<&str> = found
        .iter()
        .filter(|(_, path)| path.is_none())
        .map(|(name, _)| *name)
        .collect();
    if missing.is_empty() {
        return Ok(found.into_iter().filter_map(|(_, p)| p).collect());
    }
    let why = format!("no {} on the PATH", missing.join(" and no "));
    Err(unavailable_verdict(test, &why, ci, install))
}

/// Fails (in CI) or announces the skip (elsewhere).
fn act(verdict: Unavailable) {
    match verdict {
        Unavailable::Fail(message) => panic!("{message}"),
        Unavailable::Skip(notice) => {
            // Straight to the process's stderr: `eprintln!` in a test is captured by the test
            // harness and shown only for a failure, and this test passes.
            let _ = writeln!(std::io::stderr().lock(), "\n{notice}\n");
        }
    }
}

/// For a test that cannot run here because of `why` (a program or a recording missing): in CI
/// (`CI=true`) a panic that says why and `install`; elsewhere a notice on standard error that
/// the test did not run, why, and `install`. The caller then returns.
pub fn unavailable(test: &str, why: &str, install: &str) {
    let ci = in_ci(std::env::var_os("CI").as_deref());
    act(unavailable_verdict(test, why, ci, install));
}

/// The paths of `programs` on the `PATH`, for the test `test`. If one is missing, what
/// [`unavailable`] does, and `None`: the caller returns.
pub fn require(test: &str, programs: &[&str], install: &str) -> Option<Vec<PathBuf>> {
    let path = std::env::var_os("PATH");
    let found = programs
        .iter()
        .map(|&p| (p, find_in(p, path.as_deref())))
        .collect();
    let ci = in_ci(std::env::var_os("CI").as_deref());
    decide(test, found, ci, install).map_err(act).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    const INSTALL: &str = "sudo launch-scripts/install-browser.sh";

    #[test]
    fn a_missing_program_skips_the_test_off_ci_and_fails_it_in_ci() {
        let found = || {
            vec![
                ("chromium", Some(PathBuf::from("/usr/bin/chromium"))),
                ("chromedriver", None),
            ]
        };
        let Err(Unavailable::Skip(notice)) = decide("the browser test", found(), false, INSTALL)
        else {
            panic!("a missing program off CI must skip");
        };
        assert!(notice.starts_with("NOT RUN: the browser test"), "{notice}");
        assert!(notice.contains("no chromedriver on the PATH"), "{notice}");
        assert!(!notice.contains("no chromium"), "{notice}");
        assert!(notice.contains(INSTALL), "{notice}");
        let Err(Unavailable::Fail(failure)) = decide("the browser test", found(), true, INSTALL)
        else {
            panic!("a missing program in CI must fail");
        };
        assert!(failure.contains("no chromedriver on the PATH"), "{failure}");
        assert!(failure.contains(INSTALL), "{failure}");
    }

    #[test]
    fn every_program_found_runs_the_test_in_or_off_ci() {
        for ci in [false, true] {
            let found = vec![
                ("chromium", Some(PathBuf::from("/a/chromium"))),
                ("chromedriver", Some(PathBuf::from("/b/chromedriver"))),
            ];
            assert_eq!(
                decide("t", found, ci, INSTALL),
                Ok(vec!["/a/chromium".into(), "/b/chromedriver".into()])
            );
        }
    }

    #[test]
    fn only_ci_true_is_a_ci_run_and_programs_are_found_on_the_given_path() {
        assert!(in_ci(Some(OsStr::new("true"))));
        for other in [None, Some(""), Some("false"), Some("1"), Some("TRUE ")] {
            assert!(!in_ci(other.map(OsStr::new)), "{other:?}");
        }
        let dir = std::env::temp_dir().join(format!("appj-tools-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("some-tool"), "").unwrap();
        let path = std::env::join_paths(["/nonexistent-dir".into(), dir.clone()]).unwrap();
        assert_eq!(
            find_in("some-tool", Some(&path)),
            Some(dir.join("some-tool"))
        );
        assert_eq!(find_in("another-tool", Some(&path)), None);
        assert_eq!(find_in("some-tool", None), None);
        // An empty entry is not the current directory here.
        assert_eq!(find_in("some-tool", Some(OsStr::new(""))), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
