//! `appj`: the command-line tools of the project. The program is the library's [`appj::app`]
//! (why it lives there is said there).

fn main() -> std::process::ExitCode {
    appj::app::main()
}
