"""The appearance layer (issue 15): what more bits buy beyond SADM's face, learned identically at both ends."""
