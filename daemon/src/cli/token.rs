//! `shaker token show|rotate`: the daemon's API tokens (TCP credentials), read from and written
//! to `<data_dir>/tokens` (0600) as the daemon's user; docs/security.md.

use std::path::PathBuf;

use anyhow::Context;

use crate::service::auth::{self, Token};
use crate::service::config::Config;

#[derive(Debug, clap::Subcommand)]
pub enum TokenCommand {
    /// Print a token (the `operator` one unless --name), for `--token-file` or $SHAKER_TOKEN.
    Show(TokenArgs),
    /// Replace a token's secret (every token without --name); the running daemon takes the new
    /// one at its next request, and the old one stops working.
    Rotate(TokenArgs),
}

#[derive(Debug, clap::Args)]
pub struct TokenArgs {
    /// The daemon's configuration file (its data_dir holds the tokens); without it, the
    /// defaults (./shaker-data).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Which token: `operator` (operating) or `viewer` (watching), as the file names them.
    #[arg(long)]
    pub name: Option<String>,
    /// Print every token as `name role secret`.
    #[arg(long, conflicts_with = "name")]
    pub all: bool,
}

fn data_dir(args: &TokenArgs) -> anyhow::Result<PathBuf> {
    let config = match &args.config {
        Some(p) => Config::from_file(p)?,
        None => Config::default(),
    };
    Ok(config.data_dir)
}

fn print(tokens: &[Token], args: &TokenArgs) -> anyhow::Result<()> {
    if args.all {
        for t in tokens {
            println!("{} {} {}", t.name, t.role.name(), t.secret);
        }
        return Ok(());
    }
    let name = args.name.as_deref().unwrap_or("operator");
    let t = tokens
        .iter()
        .find(|t| t.name == name)
        .with_context(|| format!("no token named `{name}`"))?;
    println!("{}", t.secret);
    Ok(())
}

pub fn run(cmd: TokenCommand) -> anyhow::Result<()> {
    match cmd {
        TokenCommand::Show(a) => {
            let dir = data_dir(&a)?;
            let path = auth::tokens_path(&dir);
            if !path.exists() {
                anyhow::bail!(
                    "{} does not exist: the daemon makes it at its first start (or run `shaker \
                     token rotate` to make it now)",
                    path.display()
                );
            }
            print(&auth::read_tokens(&path)?, &a)
        }
        TokenCommand::Rotate(a) => {
            let dir = data_dir(&a)?;
            std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
            let tokens = auth::rotate_tokens(&dir, a.name.as_deref())?;
            eprintln!(
                "rotated {} in {}; clients holding the old secret are refused from now on",
                a.name.as_deref().unwrap_or("every token"),
                auth::tokens_path(&dir).display()
            );
            print(&tokens, &a)
        }
    }
}
