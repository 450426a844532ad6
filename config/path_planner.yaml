# path_planner defaults: the paper's closed circle (Fig. 5: center about (11, -3), radius 10 m),
# counter-clockwise, starting at the bottom (11, -13) heading +x.
path_planner:
  ros__parameters:
    autostart: true              # configure and activate at start (false: a lifecycle manager does)
    path.type: circle            # circle | line | figure_eight | s_curve | waypoints | csv | route
    path.center: [11.0, -3.0]    # circle, figure_eight [m]
    path.radius: 10.0            # circle [m]
    path.direction: ccw          # circle: ccw | cw
    path.start_angle: -1.5707963267948966  # circle: polar angle of s = 0 [rad]
    path.start: [0.0, 0.0]       # line, s_curve [m]
    path.end: [20.0, 0.0]        # line [m]
    path.heading: 0.0            # s_curve [rad]
    path.length: 20.0            # s_curve shift length [m]
    path.offset: 5.0             # s_curve lateral shift, left positive [m]
    path.lead: 5.0               # s_curve straights before and after [m]
    path.half_length: 10.0       # figure_eight half extent along x [m]
    path.half_width: 5.0         # figure_eight half extent along y [m]
    path.waypoints: [0.0, 0.0, 10.0, 0.0, 20.0, 5.0, 30.0, 5.0]  # waypoints: x0, y0, x1, ... [m]
    path.csv_file: ''            # csv: file of "x, y" lines
    path.closed: false           # waypoints, csv: closed loop
    path.route_file: ''          # route: YAML or CSV of x, y, direction (forward | reverse)
    path.knot_spacing: 0.1       # internal path model knot spacing [m]
    frame_id: odom
    sample_spacing: 0.1          # published pose spacing [m]
