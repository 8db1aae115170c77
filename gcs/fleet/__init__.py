"""Fleet state, link supervision, bring-up and the control tick (pure, no I/O)."""
