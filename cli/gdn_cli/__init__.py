"""The `gdn` command line (`gdn_cli.main`): wiring only, each command imported when it runs."""
