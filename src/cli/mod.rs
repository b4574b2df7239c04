//! The command line of the `pickcell` binary: one module per subcommand.

pub mod locate;
pub mod robot;
