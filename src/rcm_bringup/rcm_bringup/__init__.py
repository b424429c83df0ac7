"""rcm_bringup: starting the stack (demo, launcher), recording and replaying it (rcm_record, rcm_replay),
sending instructions (rcm_say), and the nodes' default parameter files (config/)."""
