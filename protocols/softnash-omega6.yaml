# The paper's study: Soft-Nash virtual fixtures on a Force Dimension Omega.6
# (shared/paper/softnash-methods.tex, "Implementation" and "User Study Design").
# Validate with `softnash validate protocols/softnash-omega6.yaml`; editors can use
# `softnash protocol schema` for completion.
schema_version: 1

study:
  name: softnash-omega6
  seed: 7                       # study seed: schedules, trial seeds, simulated participants
  description: >-
    Within-subjects 3-D tracking study, 8 assistance modes, one 60 s trial per mode,
    SoAS and NASA-TLX after every trial (Inui & Ryu, SoftNash).

trial:
  duration_s: 60                # paper: "track the moving 3D target point for 60 s"
  sample_rate_hz: 1000          # paper: assistive forces rendered at ~1 kHz
  fade_in_s: 0.5                # paper: "fade forces smoothly at trial boundaries"
  fade_out_s: 0.5
  countdown_s: 3

device:
  backend: omega6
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

modes:                          # paper: M = {CLASSIC, NASH_tau for tau in {0,1,2,3,5,8}, NONE}
  - {name: CLASSIC, kind: classic}
  - {name: NASH_0, kind: softnash, tau: 0}
  - {name: NASH_1, kind: softnash, tau: 1}
  - {name: NASH_2, kind: softnash, tau: 2}
  - {name: NASH_3, kind: softnash, tau: 3}
  - {name: NASH_5, kind: softnash, tau: 5}
  - {name: NASH_8, kind: softnash, tau: 8}
  - {name: NONE, kind: none}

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

participant_info:               # asked once at the start of a new session (`run --info FILE` scripts it)
  title: About you
  instructions: >-
    Before we start, three short questions. Your answers are stored with your data under
    your participant number, not your name.
  fields:
    - name: handedness
      type: choice
      prompt: Which hand do you write with?
      choices: [right, left, ambidextrous]
      eligible: [right]         # paper: "Twelve right-handed volunteers"
      refusal: >-
        This study follows the paper, which tested right-handed participants only:
        the Omega.6 is set up for the right hand. Thank you for volunteering.
    - name: age
      type: integer
      prompt: How old are you (years)?
      min: 18
      max: 99
      simulated_range: [20, 40] # `softnash simulate` draws ages from this range
    - name: haptic_experience
      type: choice
      prompt: How often have you used a force-feedback (haptic) device before?
      choices: [none, some, regular]

familiarization:                # paper: "a short familiarization block before data collection"
  instruction: >-
    First a short practice to get to know the handle and the task. Nothing of the
    practice is analysed.
  questionnaires: false         # practice asks no questionnaires
  trials:
    - mode: NONE                # the handle without assistance: the task and the display
      duration_s: 60
      instruction: >-
        Practice: keep the cursor on the target as closely as you can, moving naturally.
        The handle does not help you in this practice trial.

breaks:                         # paper: "Short breaks were provided between trials to reduce fatigue"
  after_each_trial_s: 30        # at least 30 s after every trial's questionnaires
  every_n_trials: 4             # and a longer rest at half time (after trial 4 of 8)
  duration_s: 120
