# trackexp lab file: what differs between rigs. Every key is shown with its default;
# delete what you do not change. Use it with --lab examples/lab.yaml (any command that runs
# the experiment), and check what a command will use with
#   trackexp config show --lab examples/lab.yaml
# A misspelt key or a value out of range is refused with the file, key and what was expected.

name: default               # a name for this rig, stored in every record's config_yaml

loop:
  rate_hz: 100              # loop rate, Hz (10..1000); the seed's simulations used 100 Hz
  spin_margin_us: 50        # without SCHED_FIFO: sleep until this long before each deadline, then spin, us
  nap_us: 2000              # without SCHED_FIFO: a longer sleep ends in a second sleep this long, us (0: one)
  max_catchup_ticks: 3      # a tick later than this many periods is counted as missed
  flush_interval_s: 0.5     # the record is flushed at least this often, s (<= 1: a crash loses less)
  switch_interval_us: 200.0 # sys.setswitchinterval of the loop process, us (GIL hand-over)
  prepare_lead_us: 500      # the tick's input-free part runs this long before its deadline, us (0: after)
  spin_rehearsal: true      # the spin before a deadline rehearses the tick (written nowhere), to 20 us before it
  spin_whole_period: auto   # never sleep between ticks: auto (when the loop has a CPU of its own), always, never
  ring_s: 30.0              # seconds of ticks the shared ring holds: how long display and recorder may stall

screen:
  mode: offscreen           # offscreen (SDL dummy), window, fullscreen or none
  monitor: 0                # monitor index for window / fullscreen
  vsync: true               # wait for the vertical blank when flipping
  width_px: 1920            # screen resolution, px (fullscreen: must be the monitor's)
  height_px: 1080
  # scale, degrees to pixels: px_per_deg, OR width_mm together with mm_per_deg;
  # neither: 80 px/deg
  px_per_deg: null          # px per degree of the signals
  width_mm: null            # visible width of the screen, mm
  mm_per_deg: null          # mm on the screen per degree of the signals
  target_size_px: 64        # white target square, px (larger than the follower)
  follower_size_px: 40      # green follower square, px
  target_color: [255, 255, 255]   # RGB 0..255
  follower_color: [0, 200, 0]
  background: [20, 20, 20]
  sign: 1                   # +1: stick to the right moves the green square right; -1: reversed
  refresh_hz: 60.0          # nominal refresh when the driver reports none (offscreen), Hz
  score_hold_s: 2.0         # the score stays up this long after a run in auto mode, s

stick:
  source: sim               # sim (simulated pilot) or can (the lab's side-sticks)
  sim_via_can: true         # the simulated stick's frames travel the CAN decode path
  device_rate_hz: 100.0     # the stick's send rate, Hz
  stale_periods: 5          # silent for more than this many device periods: a stale fault
  stale_value: neutral      # input while stale: neutral (0) or hold (last valid value)
  can_receive: process      # CAN input: a receive process (shared memory), thread, or poll (in the tick)
  sim_sender: process       # the simulated stick (pilot + sender): process (its own), or thread
  can:
    profile: j1939-bjm1     # j1939-bjm1, lab, or a YAML mapping file for a user DBC
    interface: virtual      # python-can interface: socketcan, pcan, kvaser, vector, virtual ...
    channel: trackexp       # python-can channel, e.g. can0, PCAN_USBBUS1
    bitrate: null           # bit rate, e.g. 250000 (null: the interface's default)
    stick_sa: 51            # J1939 source address of the right (control) stick, 0x33
    button_sa: 52           # J1939 source address of the left (button) stick, 0x34

button:
  debounce_ms: 20.0         # edges this close are one press; a button still changing after it: a fault (0: off)

realtime:                   # real-time settings of the loop process; each reports whether it applied
  sched_fifo: auto          # SCHED_FIFO for the loop when allowed (root, CAP_SYS_NICE or rtprio; docs/realtime.md); true; false
  fifo_priority: 50         # its priority, 1..99
  fifo_spin_us: 300         # under SCHED_FIFO: sleep until this long before each deadline, then spin, us
  fifo_spin_max_us: 2500    # under SCHED_FIFO: the margin grows up to this after late wake-ups, us (0: fixed)
  deadline_phase: true      # under SCHED_FIFO: the deadlines between the CPU's periodic interruptions (probed 150 ms)
  cpu_affinity: []          # CPUs the loop process may run on, e.g. [3]
  isolate_loop_cpu: true    # during a run the loop has a CPU (the last, or cpu_affinity) to itself
  main_nice: -10            # nice of the display and recorder threads during a run (best effort)
  slice_us: 100             # without SCHED_FIFO: the loop's fair-scheduler slice, us (Linux >= 6.12; 0: default)
  timerslack_ns: 1          # the loop's timer slack, ns (the kernel's default: 50 us late; 0: leave it)
  own_autogroup: true       # without SCHED_FIFO: the loop process in a session (autogroup) of its own
  cpu_dma_latency: false    # hold /dev/cpu_dma_latency at 0 (no deep C-states)
  lock_memory: false        # mlockall the loop process

timing_limits:              # pass/fail limits of trackexp timing-check
  p99_lateness_us: 1000.0   # 99th percentile of tick lateness, us
  max_lateness_ms: 20.0     # worst tick lateness, ms
  max_missed_ticks: 0       # ticks not served in real time
  max_dropped_frames_pct: 1.0   # dropped display frames, % of the frames

stall_limits:               # beyond any of these the loop stalled and the run is marked invalid
  max_missed_ticks: 50      # ticks not served in real time over the whole run
  max_gap_s: 0.5            # longest time between the wake-ups of two consecutive ticks, s
  max_input_age_s: 0.5      # oldest stick sample a tick may use, s (judged on the loop's clock:
                            # stick_stale; a receive or sender process silent this long: frozen)

monitor:                    # the experimenter's monitor window (--monitor-window)
  seconds: 10.0             # time window of the strip charts, s
  ranges:                   # full scale (+/-) of each strip, deg; the defaults clip none of the seed's signals
    ft: 5.0                 # the forcing function reaches 4.2 deg (Table 2's amplitudes added up)
    y: 12.0                 # y and e: the participant screen's half-width at 80 px/deg
    e: 12.0
    u: 15.0                 # the stick's maximum deflection
