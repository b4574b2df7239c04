//! The `pickcell` binary: parse the command line, load config, hand over to the library.

fn main() -> anyhow::Result<()> {
    anyhow::bail!("no commands yet")
}
