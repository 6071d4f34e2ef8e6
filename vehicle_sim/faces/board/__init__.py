"""vehicle_sim playing a flight controller: `face` (BoardFace, the link), `messages` (the pure message
builders), `streams` (what streams at which rate), `options` (the --board-option settings)."""
