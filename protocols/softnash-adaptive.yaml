# Adaptive version of the study: the softness tau of the Soft-Nash fixture is tuned per
# participant online by Bayesian optimisation (docs/tuning.md), then the recommended tau is
# compared with the classic fixture. Method: shared/paper/softnash-methods.tex ("Implementation",
# "User Study Design"); the tuning block is this study's extension, not part of the paper.
# Validate with `softnash validate protocols/softnash-adaptive.yaml`; editors can use
# `softnash protocol schema` for completion.
schema_version: 1

study:
  name: softnash-adaptive
  seed: 7                       # study seed: schedules, trial seeds, simulated participants
  description: >-
    Personalised softness: 10 trials whose tau is chosen after each trial from the
    participant's own accuracy, conflict and workload ratings, then 2 trials at the
    recommended tau and 2 with the classic fixture (counterbalanced).

trial:
  duration_s: 20                # long enough for the excursions that make conflict (3-6 a minute)
  sample_rate_hz: 1000          # paper: assistive forces rendered at ~1 kHz
  fade_in_s: 0.5                # paper: "fade forces smoothly at trial boundaries"
  fade_out_s: 0.5
  countdown_s: 3

device:
  backend: sim
  omega6:
    index: null                 # first device found
    gravity_compensation: true  # the SDK's gravity compensation of the linkage
    watchdog_ms: 20             # device drops forces if the servo stalls for 20 ms
    brakes_on_close: true
  sim:                          # used by `--device sim` and `softnash simulate`
    mass_scale: 1.0
    damping_scale: 1.0
    position_noise_m: 1.0e-5    # Omega.6 linear resolution < 0.01 mm (data sheet)
    velocity_noise_m_s: 1.0e-4
    quantization_m: 1.0e-5

stylus:
  # Apparent mass and viscous damping at the Omega.6 handle: a few hundred grams of
  # linkage inertia and light friction. The hand's own mass and damping are part of
  # the simulated participant (population.arm_*), not of the fixture's model.
  mass_kg: 0.3
  damping_Ns_per_m: 2.0

controller:
  # Robot stage cost l_r = e'Q_r e + u_r'R_r u_r + tau (u_r - alpha u_h)'S(u_r - alpha u_h),
  # per servo step. Q_r/R_r sets the hard fixture's stiffness: with these numbers NASH_0
  # has 612 N/m and 19.6 N s/m (`softnash gains`), comparable to the classic fixture below.
  Q_r: 4.0e5                    # 1/m^2, position error
  Q_r_velocity: 100.0           # s^2/m^2, velocity error (adds damping)
  R_r: 1.0                      # 1/N^2, robot effort
  S: 1.0                        # 1/N^2, metric of the soft attraction (S = R_r: tau = 1 halves the gain)
  alpha: 1.0                    # blend with the human command
  human_command_gain_Ns_per_m: 1.5  # u_h = 1.5 N s/m * stylus velocity; below the 2 N s/m damping
  value_function: literal       # one P_r from the unregularised DARE (the paper as written)
  classic:                      # "tuned conventional VF": high-gain PD on the tracking error
    stiffness_N_per_m: 600.0
    damping_Ns_per_m: 20.0
  human:                        # human player's cost l_h = e'Q_h e + u_h'R_h u_h (LQ game, simulator)
    Q_h: 400.0
    Q_h_velocity: 4.0
    R_h: 1.0

modes:                          # the fixed modes; the tuned trials use an ad-hoc NASH mode at the chosen tau
  - {name: CLASSIC, kind: classic}  # the comparison condition (tuning.comparison_mode)
  - {name: NASH_2, kind: softnash, tau: 2}  # the paper's middle softness (the fixed-tau baseline)

safety:
  max_force_N: 10.0             # below the Omega.6's 12 N continuous force (data sheet)
  max_velocity_m_s: 1.5         # faster than any tracking motion: a runaway aborts the trial
  watchdog_late_s: 0.005        # a step 5 ms late gets zero force and is marked
  workspace:                    # inside the Omega.6's 160 mm x 110 mm translational workspace
    min_m: [-0.05, -0.06, -0.045]
    max_m: [0.05, 0.06, 0.045]

target:                         # paper: "bounded random walk with low-pass filtering and workspace saturation"
  amplitude_m: [0.015, 0.025, 0.018]
  bandwidth_hz: 0.25
  filter_order: 2
  margin_m: 0.01
  start_at_center_s: 1.0

questionnaires:                 # after every trial
  - {name: soas}                # SoAS adapted to teleoperation, 10 items, 1-7
  - {name: tlx}                 # NASA-TLX, 6 subscales, 0-100 (Raw TLX)

population: {}                  # simulated participants: defaults, see docs/simulated-participant.md

tuning:                         # online tuning of tau per participant (docs/tuning.md)
  parameter:
    name: tau
    range: [0.1, 12.0]          # the paper's modes span tau = 0 .. 8; from tau 13.8 up this fixture would
                                # drive a released stylus (`softnash gains`), refused on the Omega.6
    log_scale: true             # softness acts multiplicatively (S tau against R_r)
    grid_points: 201            # the acquisition is maximised on this fixed grid
  tuning_trials: 10             # trials whose tau the optimiser chooses
  comparison_trials: 2          # then 2 x CLASSIC and 2 x recommended tau, order counterbalanced
  comparison_mode: CLASSIC
  objective:                    # cost J = sum_k w_k m_k / s_k, minimised
    rms_mm: {weight: 1.0, normalise: baseline}      # accuracy, / mean of the first 2 trials
    conflict_J: {weight: 1.0, normalise: baseline}  # fighting the fixture, / mean of the first 2 trials
    tlx: {weight: 0.5, scale: 50.0}                 # workload 0..100 (higher is worse)
  baseline_trials: 2
  acquisition:
    method: ei                  # expected improvement (or ucb)
    xi: 0.01                    # exploration margin, standardised units
    initial_trials: 3           # space-filling first taus before the GP is used
    restarts: 3                 # seeded restarts of the kernel fit
  seed: 11                      # combined with the participant ID
