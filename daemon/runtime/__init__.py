"""The daemon's runtime: the loop, its clock, the state machine, the safety filter, sd_notify,
real-time set-up, the daemon's config, and the service's life cycle (`service`)."""
