//! The documentation against the code: the pages' links and quoted output
//! (`pages`), the configuration page against the config schema
//! (`config_page`) and the CLI page against every command's `--help`
//! (`cli_page`).

#[path = "../common/mod.rs"]
mod common;

mod cli_page;
mod config_page;
mod pages;
