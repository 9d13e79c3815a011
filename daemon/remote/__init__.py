"""The Zenoh remote: the commands' schema (`commands`, REMOTE.md), the daemon's server and
services (`server`), and the client `standup ctl` uses (`client`)."""
