//! Every command's `--help` shows an example. The commands are enumerated from `topomap help` (and each group's
//! own list), so commands added later are covered without editing this test.

mod common;

use common::topomap;

/// The subcommand names listed under `Commands:` in a help text, without `help` itself.
fn subcommands(help: &str) -> Vec<String> {
    help.lines()
        .skip_while(|l| l.trim() != "Commands:")
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|name| *name != "help")
        .map(str::to_string)
        .collect()
}

#[test]
fn every_command_has_help_with_an_example() {
    let top = topomap(["help"]).ok();
    let mut queue: Vec<Vec<String>> = subcommands(&top).into_iter().map(|c| vec![c]).collect();
    assert!(queue.len() >= 5, "too few commands found in:\n{top}");
    assert!(queue.contains(&vec!["map".to_string()]), "{top}");
    let mut checked = Vec::new();
    let mut missing = Vec::new();
    while let Some(path) = queue.pop() {
        let mut args = path.clone();
        args.push("--help".into());
        let help = topomap(&args).ok();
        let subs = subcommands(&help);
        if !help.contains("Example:") {
            missing.push(path.join(" "));
        }
        for sub in subs {
            let mut p = path.clone();
            p.push(sub);
            queue.push(p);
        }
        checked.push(path.join(" "));
    }
    assert!(
        checked.iter().any(|c| c.contains(' ')),
        "no nested commands (eval …, weights …) found: {checked:?}"
    );
    assert!(
        missing.is_empty(),
        "no `Example:` in the --help of: {missing:?}"
    );
}

#[test]
fn help_goes_to_stdout_and_errors_to_stderr_once() {
    let run = topomap(["map", "--help"]);
    assert_eq!(run.code, 0);
    assert!(run.stdout.contains("Usage:") && run.stderr.is_empty());
    // A usage error is clap's, exit code 2, on stderr only.
    let run = topomap(["map", "--no-such-flag"]);
    assert_eq!(run.code, 2);
    assert!(run.stdout.is_empty() && run.stderr.contains("--no-such-flag"));
}

/// The defaults `map --help` states are the mapper's own (they are written in the help text, so a change to
/// `Params::default()` must show here).
#[test]
fn map_help_states_the_mapper_defaults() {
    let help = topomap(["map", "--help"]).ok();
    let p = topomap_mapper::Params::default();
    let flat = help.split_whitespace().collect::<Vec<_>>().join(" ");
    for (flag, value) in [
        ("--lambda", p.lambda.to_string()),
        ("--alpha", p.alpha.to_string()),
        ("--tau", p.tau.to_string()),
        ("--gamma", p.gamma.to_string()),
        ("--beta", p.beta.to_string()),
    ] {
        let at = flat
            .find(flag)
            .unwrap_or_else(|| panic!("no {flag} in:\n{help}"));
        let next = flat[at + 2..]
            .find(" --")
            .map_or(flat.len(), |i| at + 2 + i);
        assert!(
            flat[at..next].contains(&format!("[default: {value}]")),
            "{flag}: no [default: {value}] in {:?}",
            &flat[at..next]
        );
    }
}
