//! `pickcell-ursim`: the simulated UR controller (RTDE, dashboard and script ports on loopback).

fn main() -> anyhow::Result<()> {
    anyhow::bail!("pickcell-ursim is not built yet")
}
