# Per-dataset constants of the GNM datasets (the reference data_config.yaml values).
# metric_waypoint_spacing: metres between consecutive frames at the recorded rate; action labels are
# divided by metric_waypoint_spacing * waypoint_spacing. action_stats: the per-dimension range that
# the diffusion policy normalises action deltas into [-1, 1] with.
action_stats:
  min: [-2.5, -4]
  max: [5, 4]
recon:
  metric_waypoint_spacing: 0.25
scand:
  metric_waypoint_spacing: 0.38
go_stanford:
  metric_waypoint_spacing: 0.12
sacson:
  metric_waypoint_spacing: 0.255
tartan_drive:
  metric_waypoint_spacing: 0.72
cory_hall:
  metric_waypoint_spacing: 0.06
seattle:
  metric_waypoint_spacing: 0.35
