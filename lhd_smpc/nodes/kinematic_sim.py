"""
kinematic_sim: the articulated vehicle with slip, simulated, on ROS topics.

Subscribes ``cmd_articulation`` (the stamped command, sensor_msgs/JointState: velocity [u]
[rad/s] of ``joint_name``, stamped with the state it answers; :mod:`lhd_smpc.nodes.conversions`);
publishes ``odom``
(nav_msgs/Odometry of the front axle), ``joint_states`` (``articulation_joint``: gamma, gamma_dot),
``true_slip`` (geometry_msgs/Vector3Stamped, x = beta, y = alpha), the noise-free
``ground_truth/odom`` and ``ground_truth/joint_states`` (for evaluation only: a real vehicle has
neither; each built and sent only while someone subscribes to it), and, with ``publish_clock``,
``/clock``. Each measurement's ``joint_states`` goes out before its ``odom``, so a node that
fires on the odometry finds the articulation of the same stamp there already. The model and the
slip profiles live in :mod:`lhd_smpc.vehicle` and :mod:`lhd_smpc.slip`; this node only converts.

Two modes (``mode``):

- ``lockstep``: a command is paired with the state it answers by its stamp: one stamped with
  the current state's stamp advances the vehicle exactly ``control_period`` seconds, then
  odom, joint_states and true_slip go out with the one stamp ``t0 + t_sim``. With
  ``measurements_per_command`` N > 1 the period is advanced in N equal pieces and each piece's
  state goes out with its own stamp, the last at the new control instant: odometry N times
  faster than the control loop, as on a vehicle (the slip estimator fuses every one; the
  switching MPC answers the control instants only). A command stamped otherwise answers
  another state (a late duplicate, or a state never published) and is refused, counted in the
  diagnostics (``command``), the state unchanged. At start, and whenever ``resend_period``
  wall seconds pass without a command, the current state is published again with the same
  stamp, so a loop started in any order gets going.
- ``realtime``: a timer at ``publish_rate`` on the node clock integrates the time elapsed with
  the newest command held and publishes. No command for ``command_timeout`` seconds: the
  watchdog holds gamma_dot = 0 and reports ERROR (WARN before the first command ever came) until
  commands come back, which releases it by itself.

``joint_states`` velocity is the mean articulation rate actually applied over the interval that
ends at the stamp (the control period in lockstep, the tick in real time): what the slip
estimator integrates, also when the articulation reaches its bound within the interval.

Speed belongs to the plant: ``speed``, or with ``speed_profile.type`` time or distance a signed
profile (:class:`lhd_smpc.speed.SpeedProfile`, stops included), evaluated at the middle of every
integrated interval; odom ``twist.twist.linear.x`` reports it signed (negative in reverse).

A non-finite command is rejected, counted in diagnostics and never integrated.

The honest plant (all off by default: the paper's): ``actuator_time_constant`` and
``actuator_delay`` put a first-order lag and a dead time between the command and the hinge
(:mod:`lhd_smpc.actuator`); ``joint_states`` then reports the rate and angle the hinge actually
has, never the command. ``localization.*`` delivers the measured pose late (with its true
stamp), loses measurements, adds outliers or a glitch (:mod:`lhd_smpc.localization`): the
``odom`` and ``joint_states`` of one measurement travel together. Latency and dropouts need
``mode: realtime``: in lockstep the loop answers each state as it comes, so a state held back
or lost stops it.
"""

import math

from geometry_msgs.msg import Vector3Stamped
from lhd_smpc.localization import Localization
from lhd_smpc.nodes.conversions import command_of, fill_pose, seconds_to_stamp, stamp_to_seconds
from lhd_smpc.nodes.diagnostics import Diagnostics
from lhd_smpc.nodes.managed import ManagedNode
from lhd_smpc.nodes.parameters import (LIFECYCLE_PARAMETERS, NodeParameters, ParamSpec,
                                       shared_parameters)
from lhd_smpc.nodes.qos import LATEST_QOS, SENSOR_DEPTH, sensor_qos, SENSOR_QOS_OVERRIDES
from lhd_smpc.nodes.runner import run_node
from lhd_smpc.settings import (actuator_params, localization_settings, measurement_noise,
                               slip_profile_of, speed_profile_of, SPEED_PROFILE_TYPES,
                               vehicle_params)
from lhd_smpc.slip import MAX_SLIP, paper_harsh_switching
from lhd_smpc.vehicle import GAMMA, Simulator, THETA, X, Y
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

MODES = ('lockstep', 'realtime')
# Shortest piece of a lockstep period between two published states [s]: the switching MPC
# tells the control instants from the stamps to 1 us.
MIN_PIECE = 1e-5
# Longest interval a realtime tick integrates [s]; a longer one is a clock jump.
MAX_TICK = 1.0
_PAPER = paper_harsh_switching()

SPECS = LIFECYCLE_PARAMETERS + shared_parameters('control_period', 'speed') + shared_parameters(
    'l_f', 'l_r', 'gamma_min', 'gamma_max', 'gamma_rate_max', read_only=True) + (
    ParamSpec('mode', 'lockstep', 'lockstep: one control_period per command; realtime: '
              'integrate on a timer at publish_rate', choices=MODES, read_only=True),
    ParamSpec('measurements_per_command', 1, 'lockstep: states published per command, evenly '
              'spaced over control_period, the last at the new control instant (10 at T_s 0.2 '
              's: 50 Hz odometry); the odom and joint_states history holds at least that many',
              low=1, high=1000, read_only=True),
    ParamSpec('integration_step', 0.01, 'largest RK4 step', 's', low=1e-5, high=1.0),
    ParamSpec('publish_rate', 50.0, 'integration and publication rate in realtime', 'Hz',
              low=0.1, high=1000.0),
    ParamSpec('command_timeout', 0.5, 'realtime watchdog: no command for this long means '
              'gamma_dot = 0 and an ERROR diagnostic', 's', low=1e-3),
    ParamSpec('resend_period', 1.0, 'lockstep: re-publish the current state after this long '
              'without a command (wall time)', 's', low=1e-3),
    ParamSpec('publish_clock', False, 'publish /clock with the simulation stamps',
              read_only=True),
    ParamSpec('start_time', -1.0, 'lockstep stamp t0 of t_sim = 0; negative: the node clock '
              'at start (realtime always uses the node clock)', 's', read_only=True),
    ParamSpec('odom_frame', 'odom', 'fixed frame of the odometry pose (header.frame_id)'),
    ParamSpec('base_frame', 'base_link', 'front body frame (odom child_frame_id, true_slip '
              'frame_id)'),
    ParamSpec('joint_name', 'articulation_joint', 'JointState name of the articulation'),
    ParamSpec('speed_profile.type', 'constant', 'signed speed profile: constant (speed), time '
              '(v at speed_profile.breaks in s) or distance (breaks in travelled m), linear in '
              'between, stops included', choices=SPEED_PROFILE_TYPES),
    ParamSpec('speed_profile.breaks', [0.0], 'time or distance profile: increasing breaks',
              's or m'),
    ParamSpec('speed_profile.values', [2.0], 'time or distance profile: signed speed at each '
              'break', 'm/s', low=-20.0, high=20.0),
    ParamSpec('speed_profile.creep', 0.1, 'distance profile: least speed magnitude before the '
              'last break (a zero speed by distance is never reached)', 'm/s', low=0.0),
    ParamSpec('speed_profile.stand', 0.0, 'distance profile: standing time at each break of '
              'speed 0 (a stop)', 's', low=0.0),
    ParamSpec('initial.x', 0.0, 'initial front axle x in odom', 'm', read_only=True),
    ParamSpec('initial.y', 0.0, 'initial front axle y in odom', 'm', read_only=True),
    ParamSpec('initial.yaw', 0.0, 'initial front body heading theta_f', 'rad',
              read_only=True),
    ParamSpec('initial.articulation', 0.0, 'initial articulation gamma', 'rad',
              read_only=True),
    ParamSpec('slip.type', _PAPER['type'], 'slip profile: constant, piecewise_time, '
              'piecewise_distance, regions or random_walk',
              choices=('constant', 'piecewise_time', 'piecewise_distance', 'regions',
                       'random_walk')),
    ParamSpec('slip.beta', [float(b) for b in _PAPER['beta']], 'front slip beta: constant '
              'and random_walk one value (the mean), piecewise one per piece, regions one '
              'per box', 'rad', low=-MAX_SLIP, high=MAX_SLIP),
    ParamSpec('slip.alpha_equal', True, 'rear slip alpha = beta (the paper assumption); '
              'false: alpha from slip.alpha and slip.background_alpha'),
    ParamSpec('slip.alpha', [0.0], 'rear slip alpha, as slip.beta (used when '
              'slip.alpha_equal is false)', 'rad', low=-MAX_SLIP, high=MAX_SLIP),
    ParamSpec('slip.times', [float(t) for t in _PAPER['times']], 'piecewise_time: start '
              'time of each piece, increasing', 's'),
    ParamSpec('slip.distances', [0.0], 'piecewise_distance: start of each piece in '
              'travelled distance, increasing', 'm'),
    ParamSpec('slip.boxes', [0.0, 0.0, 0.0, 0.0], 'regions: x_min, y_min, x_max, y_max of '
              'each box in odom, flat; the first box holding the front axle wins', 'm'),
    ParamSpec('slip.background_beta', 0.0, 'regions: beta outside every box', 'rad',
              low=-MAX_SLIP, high=MAX_SLIP),
    ParamSpec('slip.background_alpha', 0.0, 'regions: alpha outside every box', 'rad',
              low=-MAX_SLIP, high=MAX_SLIP),
    ParamSpec('slip.sigma', 0.005, 'random_walk: diffusion of the slip', 'rad/sqrt(s)',
              low=0.0),
    ParamSpec('slip.time_constant', 0.0, 'random_walk: mean reversion time constant; 0: '
              'plain random walk', 's', low=0.0),
    ParamSpec('slip.step', 1.0, 'random_walk: sample interval, slip held in between', 's',
              low=1e-3),
    ParamSpec('slip.limits', [-0.09, 0.09], 'random_walk: [low, high] clip; slip.beta (and '
              'slip.alpha) inside it', 'rad', low=-MAX_SLIP, high=MAX_SLIP),
    ParamSpec('noise.position_std', 0.0, 'std of the published x, y', 'm', low=0.0),
    ParamSpec('noise.heading_std', 0.0, 'std of the published heading', 'rad', low=0.0),
    ParamSpec('noise.articulation_std', 0.0, 'std of the published articulation', 'rad',
              low=0.0),
    ParamSpec('seed', 0, 'seed of the measurement noise, the localisation faults and a '
              'random_walk slip', low=0, read_only=True),
    ParamSpec('actuator_time_constant', 0.0, 'first-order lag tau of the articulation rate '
              'after the dead time (dr/dt = (u(t - d) - r) / tau); 0: gamma_dot = u', 's',
              low=0.0, high=10.0, read_only=True),
    ParamSpec('actuator_delay', 0.0, 'dead time d from the command to the articulation valve',
              's', low=0.0, high=5.0, read_only=True),
    ParamSpec('localization.latency', 0.0, 'the measured state is published this late, with '
              'its true stamp (realtime only)', 's', low=0.0, high=5.0, read_only=True),
    ParamSpec('localization.glitch_offset', [0.0, 0.0], 'a glitch moves the published '
              'position by [dx, dy]', 'm', read_only=True),
    ParamSpec('localization.glitch_start', 0.0, 'start of the glitch, in simulated time', 's',
              read_only=True),
    ParamSpec('localization.glitch_duration', 0.0, 'length of the glitch; 0: none', 's',
              low=0.0, read_only=True),
    ParamSpec('localization.dropout_probability', 0.0, 'chance that a measurement is never '
              'published (realtime only)', low=0.0, high=0.99, read_only=True),
    ParamSpec('localization.outlier_probability', 0.0, 'chance that a published position '
              'jumps by localization.outlier_size', low=0.0, high=0.99, read_only=True),
    ParamSpec('localization.outlier_size', 0.0, 'length of an outlier jump, random direction',
              'm', low=0.0, read_only=True),
)


def validate(values):
    """Refuse an inconsistent parameter set with a ``ValueError`` naming the problem."""
    for name in ('odom_frame', 'base_frame', 'joint_name'):
        if not str(values[name]).strip():
            raise ValueError(f'{name}: must not be empty')
    piece = values['control_period'] / values['measurements_per_command']
    if piece < MIN_PIECE:
        raise ValueError(f'measurements_per_command: {values["measurements_per_command"]} '
                         f'pieces of control_period {values["control_period"]} s are '
                         f'{piece:.3g} s, shorter than {MIN_PIECE} s')
    vehicle = vehicle_params(values)
    gamma = values['initial.articulation']
    if not vehicle.gamma_min <= gamma <= vehicle.gamma_max:
        raise ValueError(f'initial.articulation: {gamma!r} outside [gamma_min, gamma_max] = '
                         f'[{vehicle.gamma_min}, {vehicle.gamma_max}]')
    slip_profile_of(values)
    speed_profile_of(values)
    if values['slip.type'] == 'random_walk':
        low, high = values['slip.limits']
        means = [('slip.beta', values['slip.beta'])]
        if not values['slip.alpha_equal']:
            means.append(('slip.alpha', values['slip.alpha']))
        for name, mean in means:
            if not low <= mean[0] <= high:
                raise ValueError(f'{name}: the random_walk mean {mean[0]!r} lies outside '
                                 f'slip.limits [{low}, {high}]')
    measurement_noise(values)
    actuator_params(values)
    faults = localization_settings(values)
    if values['mode'] == 'lockstep':
        for name, value in (('latency', faults.latency),
                            ('dropout_probability', faults.dropout_probability)):
            if value:
                raise ValueError(f'localization.{name}: needs mode realtime (a lockstep loop '
                                 'waits for each state; lhd_smpc.scenario models it without '
                                 'ROS)')


class KinematicSim(ManagedNode):
    """Simulate the articulated vehicle; lockstep or real time; see the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('kinematic_sim', **kwargs)
        self.parameters = NodeParameters(self, SPECS, validate=validate, apply=self._apply)
        values = self.parameters.values
        self.lockstep = values['mode'] == 'lockstep'
        initial = (values['initial.x'], values['initial.y'], values['initial.yaw'],
                   values['initial.articulation'])
        self.speed_profile = self._profile(values)
        self.sim = Simulator(vehicle_params(values), state=initial,
                             speed=values['speed'] if self.speed_profile is None
                             else self.speed_profile(0.0, 0.0),
                             slip=slip_profile_of(values), dt=values['integration_step'],
                             actuator=actuator_params(values))
        self.noise = measurement_noise(values)
        # Deep enough for a lockstep burst.
        depth = max(SENSOR_DEPTH, values['measurements_per_command'])

        def sensor_publisher(msg_type, topic):
            return self.create_lifecycle_publisher(
                msg_type, topic, sensor_qos(depth=depth),
                qos_overriding_options=SENSOR_QOS_OVERRIDES())
        self._odom_pub = sensor_publisher(Odometry, 'odom')
        self._joint_pub = sensor_publisher(JointState, 'joint_states')
        self._slip_pub = self.create_lifecycle_publisher(Vector3Stamped, 'true_slip',
                                                         LATEST_QOS)
        self._truth_odom_pub = sensor_publisher(Odometry, 'ground_truth/odom')
        self._truth_joint_pub = sensor_publisher(JointState, 'ground_truth/joint_states')
        self._clock_pub = (self.create_lifecycle_publisher(ClockMsg, '/clock', 10)
                           if values['publish_clock'] else None)
        self.diagnostics = Diagnostics(self)
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        now = self._now()
        start = values['start_time']
        self.t0 = start if (self.lockstep and start >= 0.0) else now
        # On simulated time (the glitch's start is one); the stamps are t0 on.
        self.localization = Localization(localization_settings(values))
        self.command = 0.0
        self.commands = 0  # accepted commands
        self.applied_rate = 0.0  # mean articulation rate over the last interval [rad/s]
        self.steps = 0
        self.saturated = 0
        self.watchdog = False
        self._last_command = now
        self._last_tick = now
        self._last_publish_wall = self._wall_now()
        self._messages = None
        self._timer = None
        self._resend_timer = None
        self.diagnostics.set_status('OK', f'{values["mode"]}: unconfigured')
        self.start()

    # -- lifecycle ------------------------------------------------------------------------
    def _activate(self):
        now = self._now()
        if not self.lockstep:  # the stamps follow the clock over an inactive time
            self.t0 += now - self._last_tick
        self._last_tick = self._last_command = now
        self._create_timers(self.parameters.values)
        self.managed_subscription(JointState, 'cmd_articulation', self._on_command, LATEST_QOS)
        self.diagnostics.set_status('OK', f'{self.parameters["mode"]}: ready')
        self._publish_state()  # the current state: a loop started in any order gets going

    def _deactivate(self):
        self._timer = self._resend_timer = None  # destroyed with the managed timers
        self.diagnostics.set_status('OK', 'inactive: the vehicle holds its state, nothing is '
                                          'published')

    # -- time -----------------------------------------------------------------------------
    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _wall_now(self):
        return self._wall.now().nanoseconds * 1e-9

    @property
    def stamp(self):
        """Stamp of the current state [s]: ``t0 + t_sim``."""
        return self.t0 + self.sim.time

    # -- parameters -----------------------------------------------------------------------
    def _create_timers(self, values):
        if self._timer is not None:
            self.destroy_managed(self._timer)
            self._timer = None
        if self._resend_timer is not None:
            self.destroy_managed(self._resend_timer)
            self._resend_timer = None
        if not self.active:
            return
        if self.lockstep:
            # Polled on the steady clock: the resend works whatever the node clock does.
            self._resend_timer = self.managed_timer(0.25 * values['resend_period'],
                                                    self._on_resend, clock=self._wall)
        else:
            self._timer = self.managed_timer(1.0 / values['publish_rate'], self._on_tick)

    @staticmethod
    def _profile(values):
        """Return the speed profile, or ``None`` for the constant ``speed``."""
        return None if values['speed_profile.type'] == 'constant' else speed_profile_of(values)

    def _drive(self, duration):
        """Set the plant's speed over the next ``duration`` from the profile (at its middle)."""
        if self.speed_profile is not None:
            sim = self.sim
            sim.speed = self.speed_profile.over(duration, sim.time, sim.distance, sim.speed)

    def _apply(self, values, changed):
        if any(name.startswith('speed_profile.') for name in changed):
            self.speed_profile = self._profile(values)
        if 'speed' in changed and self.speed_profile is None:
            self.sim.speed = values['speed']
        if 'integration_step' in changed:
            self.sim.dt = values['integration_step']
        if any(name.startswith('slip.') for name in changed):
            self.sim.slip = slip_profile_of(values)
        if any(name.startswith('noise.') for name in changed):
            self.noise.position_std = values['noise.position_std']
            self.noise.heading_std = values['noise.heading_std']
            self.noise.articulation_std = values['noise.articulation_std']
        if changed & {'publish_rate', 'resend_period'}:
            self._create_timers(values)
        self.get_logger().info(f'parameters changed: {", ".join(sorted(changed))}')

    # -- input ----------------------------------------------------------------------------
    def _on_command(self, msg):
        try:
            u = command_of(msg, self.parameters['joint_name'])
        except ValueError as error:
            self.diagnostics.reject('command', f'cmd_articulation: {error}: ignored, state '
                                    'unchanged')
            return
        if self.lockstep:
            current = seconds_to_stamp(self.stamp)
            if (msg.header.stamp.sec, msg.header.stamp.nanosec) != (current.sec, current.nanosec):
                self.diagnostics.reject('command', f'cmd_articulation stamped '
                                        f'{stamp_to_seconds(msg.header.stamp):.9f} s answers '
                                        f'another state than the current {self.stamp:.9f} s: '
                                        'ignored, state unchanged')
                return
        if abs(u) > self.sim.params.gamma_rate_max:
            self.saturated += 1
        self.command = float(u)
        self.commands += 1
        self._last_command = self._now()
        if self.watchdog:
            self.watchdog = False
            self.get_logger().info('commands are back: watchdog released')
        if self.lockstep:
            pieces = self.parameters['measurements_per_command']
            piece = self.parameters['control_period'] / pieces
            for _ in range(pieces):
                self._drive(piece)
                self.applied_rate = self.sim.advance(self.command, piece)
                self._publish_state(status=False)
            self.steps += 1
            self._set_status()

    def _on_resend(self):
        if self._wall_now() - self._last_publish_wall >= self.parameters['resend_period']:
            self._publish(self._messages)
            self._set_status()

    def _on_tick(self):
        now = self._now()
        elapsed = now - self._last_tick
        self._last_tick = now
        silent = now - self._last_command
        if silent > self.parameters['command_timeout'] and not self.watchdog:
            self.watchdog = True
            if self.commands:
                self.get_logger().error(f'no command for {silent:.2f} s: gamma_dot = 0')
        rate = 0.0 if self.watchdog else self.command
        self.applied_rate = 0.0
        if 0.0 < elapsed <= MAX_TICK:
            self._drive(elapsed)
            self.applied_rate = self.sim.advance(rate, elapsed)
            self.steps += 1
        elif elapsed != 0.0:
            # A clock jump (sim time reset, a paused process): keep the stamps on the clock.
            self.t0 += elapsed
            self.get_logger().warn(f'node clock jumped by {elapsed:.3f} s: not integrated',
                                   throttle_duration_sec=5.0)
        self._publish_state()

    # -- output ---------------------------------------------------------------------------
    def _set_status(self):
        values = self.diagnostics.values
        values['mode'] = 'lockstep' if self.lockstep else 'realtime'
        values['t_sim'] = f'{self.sim.time:.3f}'
        values['steps'] = self.steps
        values['distance'] = f'{self.sim.distance:.3f}'
        values['command'] = f'{self.command:.6g}'
        values['applied_rate'] = f'{self.applied_rate:.6g}'
        values['beta'] = f'{self.sim.beta:.6g}'
        values['alpha'] = f'{self.sim.alpha:.6g}'
        values['saturated_commands'] = self.saturated
        values['watchdog'] = self.watchdog
        if self.watchdog and not self.commands:
            self.diagnostics.set_status('WARN', 'realtime: no command yet: gamma_dot = 0')
        elif self.watchdog:
            self.diagnostics.set_status(
                'ERROR', f'no command for more than {self.parameters["command_timeout"]} s: '
                'gamma_dot = 0 (watchdog)')
        elif self.lockstep and self.steps == 0:
            self.diagnostics.set_status('OK', 'lockstep: waiting for the first command')
        else:
            self.diagnostics.set_status('OK', f'{values["mode"]}: t_sim = {values["t_sim"]} s')

    def _publish_state(self, status=True):
        self._messages = self._messages_now()
        self._publish(self._messages)
        if status:
            self._set_status()

    def _messages_now(self):
        """
        Return what one publication sends: the ``/clock``, the measurements and the truth.

        The measurements are messages; the truth (``true_slip``, ``ground_truth/*``: evaluation
        only) is kept as its values, a message is built when it is published to a subscriber.
        """
        values = self.parameters.values
        # The measurement now, then those the localisation delivers now (late, or none).
        self.localization.push(self.sim.time, self.noise.apply(self.sim.state), self.sim.speed,
                               self.sim.yaw_rate(), self.applied_rate)
        measurements = [self._measurement_messages(values, self.t0 + t_sim, *sample)
                        for t_sim, *sample in self.localization.deliver(self.sim.time)]
        stamp = seconds_to_stamp(self.stamp)
        sim = self.sim
        truth = (stamp, tuple(float(value) for value in sim.state), sim.speed, sim.beta,
                 sim.alpha, sim.yaw_rate(), float(self.applied_rate))
        clock = None
        if self._clock_pub is not None:
            clock = ClockMsg()
            clock.clock = stamp
        return clock, measurements, truth

    def _slip_message(self, truth):
        stamp, _, _, beta, alpha, _, _ = truth
        slip = Vector3Stamped()
        slip.header.stamp = stamp
        slip.header.frame_id = self.parameters['base_frame']
        slip.vector.x = float(beta)
        slip.vector.y = float(alpha)
        return slip

    def _truth_odometry(self, truth):
        """Return the true pose, velocity in base_link (slip included) and yaw rate."""
        stamp, state, speed, beta, _, yaw_rate, _ = truth
        values = self.parameters.values
        odom = Odometry()
        odom.header.stamp = stamp
        odom.header.frame_id = values['odom_frame']
        odom.child_frame_id = values['base_frame']
        fill_pose(odom.pose.pose, state[X], state[Y], state[THETA])
        odom.twist.twist.linear.x = speed * math.cos(beta)
        odom.twist.twist.linear.y = speed * math.sin(beta)
        odom.twist.twist.angular.z = yaw_rate
        return odom

    def _truth_joint_state(self, truth):
        """Return the true articulation and its rate over the last interval."""
        stamp, state, _, _, _, _, applied_rate = truth
        return self._joint_state(stamp, state[GAMMA], applied_rate)

    def _joint_state(self, stamp, gamma, rate):
        """Return ``joint_states``: the articulation and the rate the hinge turned at."""
        values = self.parameters.values
        joints = JointState()
        joints.header.stamp = stamp
        joints.header.frame_id = values['base_frame']
        joints.name = [values['joint_name']]
        joints.position = [float(gamma)]
        joints.velocity = [float(rate)]
        return joints

    def _measurement_messages(self, values, stamp, measured, speed, yaw_rate, applied_rate):
        """Return the ``odom`` and ``joint_states`` of one measurement, with its stamp."""
        variance = self.noise.variance
        odom = Odometry()
        odom.header.stamp = seconds_to_stamp(stamp)
        odom.header.frame_id = values['odom_frame']
        odom.child_frame_id = values['base_frame']
        fill_pose(odom.pose.pose, measured[X], measured[Y], measured[THETA])
        covariance = [0.0] * 36
        covariance[0], covariance[7], covariance[35] = variance[X], variance[Y], variance[THETA]
        odom.pose.covariance = covariance
        # What wheel odometry reports: the wheel speed along the body, and the yaw rate.
        odom.twist.twist.linear.x = speed
        odom.twist.twist.angular.z = yaw_rate

        # The rate the hinge actually turned at over the interval, not the command.
        return odom, self._joint_state(odom.header.stamp, measured[GAMMA], applied_rate)

    def _publish(self, messages):
        clock, measurements, truth = messages
        if clock is not None:
            self._clock_pub.publish(clock)
        # Evaluation topics first: a consumer answering odom at once finds the truth recorded.
        # Built only for a topic someone subscribes to (none in a deployed or benchmark loop).
        for publisher, message_of in ((self._slip_pub, self._slip_message),
                                      (self._truth_odom_pub, self._truth_odometry),
                                      (self._truth_joint_pub, self._truth_joint_state)):
            if publisher.get_subscription_count():
                publisher.publish(message_of(truth))
        # joint_states before odom: a consumer that fires on odometry (slip_estimator,
        # tracking_error) finds the articulation of the same stamp there already, in real time
        # too, instead of the previous one.
        for odom, joints in measurements:
            self._joint_pub.publish(joints)
            self._odom_pub.publish(odom)
        self._last_publish_wall = self._wall_now()


def main(args=None):
    """Run the kinematic_sim node (console script ``kinematic_sim``)."""
    run_node(KinematicSim, args)


if __name__ == '__main__':
    main()
