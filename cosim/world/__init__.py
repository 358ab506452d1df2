"""World data in the scenario's local frame: geo frame, DSM, cell sites (numpy only, no torch)."""
