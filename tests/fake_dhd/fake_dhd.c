/*
 * A fake libdhd.so for tests: the prototypes of dhdc_subset.h (the Force
 * Dimension SDK's C API), no hardware, and a model of the device firmware as the
 * SDK documents it.  Every call is logged, one line each, "name arg arg ... -> rc",
 * to an in-library buffer (fakeDhdLog) and, when the environment variable
 * FAKE_DHD_LOG names a file, appended to that file.
 *
 * Documented behaviour modelled here (sources: the SDK header dhdc.h 3.17.5 as
 * shipped in chai3d/chai3d externals/DHD/include/dhdc.h; the SDK 3.6.0 HTML
 * reference vendored in psh117/dyros_jet dyros_jet_haptic/include/sdk-3.6.0/doc/dhd/;
 * the docstrings of the vendor's Python bindings; the drivers of chai3d
 * src/devices/CDeltaDevices.cpp, ICube-Robotics/forcedimension_ros2 and
 * jhu-saw/sawForceDimensionSDK; summarised in docs/omega6.md):
 *
 * - Firmware watchdog (dhdSetWatchdog, dhdGetWatchdog): "If the watchdog duration
 *   is exceeded before the device receives a new force command, the device
 *   firmware will disable forces."  The duration counts in 125 us steps; 0 turns
 *   it off (the state after open).  Modelled on the wall clock (CLOCK_MONOTONIC):
 *   at every call, when forces are on and more than the duration has passed since
 *   the last dhdSetForce (or since dhdEnableForce(ON)), forces go off at that
 *   moment (last command + duration): FORCE = 0, BRAKE = 1, FORCE_OFF_CAUSE =
 *   WATCHDOG (3).  A force command while forces are off is accepted (rc 0) but
 *   not applied; its log line ends "-> 0 dropped".
 * - Velocity estimator (dhdConfigLinearVelocity, default 20 ms window,
 *   dhdGetLinearVelocity): it needs at least 2 position updates (dhdGetPosition*,
 *   dhdGetLinearVelocity) inside the window before the call; otherwise the call
 *   returns -1 with DHD_ERROR_TIMEOUT (after an idle period the first reading fails).
 * - RESET mode (DHD_STATUS_RESET): with FAKE_DHD_UNCALIBRATED=1 the device opens
 *   uncalibrated; it still reports positions and still applies forces (which is
 *   why the backend must check).  The experimenter "calibrates" it (the handle
 *   pushed into its calibration position) FAKE_DHD_CALIBRATE_AFTER_MS after the
 *   open, or when a test calls fakeDhdCalibrate(); dhdWaitForReset(timeout_ms)
 *   blocks until then (timeout 0 waits for ever) and returns -1 with
 *   DHD_ERROR_TIMEOUT when the timeout passes first.
 * - Force-off causes (dhdGetStatus, DHD_STATUS_FORCE_OFF_CAUSE): NONE 0, BUTTON 1,
 *   VELOCITY 2, WATCHDOG 3, SOFTWARE 4 (dhdEnableForce(OFF), dhdStop), USBDISCN 5,
 *   DEADMAN 6.  FAKE_DHD_FORCE_OFF_AT_MS + FAKE_DHD_FORCE_OFF_CAUSE schedule one
 *   (the force button pressed, the velocity threshold crossed, the USB link lost)
 *   on the wall clock after the open; fakeDhdForceOff(cause) does it now.
 *   dhdEnableForce(ON) turns forces on again, whatever the cause (it overrides
 *   the force button, as the reference says).
 * - Saturation: a force above FAKE_DHD_SATURATION_N (default 12 N, the Omega.6's
 *   continuous force) is scaled down to it and dhdSetForce returns
 *   DHD_MOTOR_SATURATED (2): the force applied is less than the force commanded.
 * - Host stall on request: FAKE_DHD_STALL_MS with FAKE_DHD_STALL_AT_FORCE=n makes
 *   the n-th non-zero dhdSetForce since the open return only after that many ms
 *   (the host descheduled right after a command; the GIL is released, as in every
 *   ctypes call); fakeDhdStallNext(ms) stalls the next dhdSetForce.
 * - dhdGetComFreq is in kHz and, like the SDK, measures the force commands since
 *   its previous call (and resets that count); FAKE_DHD_COM_FREQ_KHZ fixes it.
 * - dhdGetTime is the host's monotonic clock in the SDK; here, by default, the
 *   n-th call since the open returns 100 + n dt (strictly increasing, for exact
 *   tests), and with FAKE_DHD_CLOCK=monotonic the wall clock.
 *
 * Configuration, read from the environment at every dhdOpen/dhdOpenID (so a
 * test sets variables, then opens):
 *   FAKE_DHD_NO_DEVICE=1        no device: open fails (DHD_ERROR_NO_DEVICE_FOUND)
 *   FAKE_DHD_DEVICE_COUNT=n     devices present (default 1); dhdOpenID(i >= n) fails
 *   FAKE_DHD_TYPE=code          system type (default 34, DHD_DEVICE_OMEGA6_RIGHT)
 *   FAKE_DHD_NAME=text          system name (default: from the type)
 *   FAKE_DHD_SERIAL=n           serial number (default 1234)
 *   FAKE_DHD_SDK=a.b.c.d        dhdGetSDKVersion (default 3.17.5.0)
 *   FAKE_DHD_FIRMWARE=x         dhdGetVersion, the controller's version (default 3.2)
 *   FAKE_DHD_COM_MODE=m         dhdGetComMode (default 1, DHD_COM_MODE_ASYNC)
 *   FAKE_DHD_COM_FREQ_KHZ=x     dhdGetComFreq fixed (default: measured)
 *   FAKE_DHD_EFFECTOR_MASS=kg   dhdGetEffectorMass (default 0.19)
 *   FAKE_DHD_BUTTON=mask        dhdGetButton(i) = bit i of mask (default 0)
 *   FAKE_DHD_UNCALIBRATED=1, FAKE_DHD_CALIBRATE_AFTER_MS=t   RESET mode (above)
 *   FAKE_DHD_FORCE_OFF_AT_MS=t, FAKE_DHD_FORCE_OFF_CAUSE=c   a force-off (above)
 *   FAKE_DHD_SATURATION_N=f     motor saturation (above)
 *   FAKE_DHD_STALL_AT_FORCE=n, FAKE_DHD_STALL_MS=ms          a host stall (above)
 *   FAKE_DHD_CLOCK=monotonic    dhdGetTime on the wall clock
 *   FAKE_DHD_COMPLIANCE_MM_PER_N=c  the handle gives way to the applied force: c F is added to
 *                               the trajectory (a lightly held handle; for the axis-sign test)
 *   FAKE_DHD_REVERSED_AXES=xyz  ... with the sign of these axes reversed (a wrong device frame)
 *   FAKE_DHD_WATCHDOG_SLACK_MS=t  tolerance added to the watchdog duration, for tests of a whole
 *                               session on a loaded, shared machine whose scheduler alone can hold a
 *                               thread for 20+ ms (default 0: the documented duration exactly)
 *   FAKE_DHD_FAIL_CALL=name     the function that fails (default dhdGetPosition)
 *   FAKE_DHD_FAIL_AT=n          ... at its n-th call since the open (1-based; 0 = never)
 *   FAKE_DHD_FAIL_MSG=text      the error string then returned by dhdErrorGetLastStr
 *   FAKE_DHD_FAIL_STICKY=1      after the failure every call fails (a disconnect)
 *   FAKE_DHD_AMPLITUDE=m, FAKE_DHD_FREQ=Hz, FAKE_DHD_DT=s   trajectory (0.005, 0.5, 0.001: the handle
 *                               within sqrt(1.5) A = 6 mm of the origin, inside a 10 mm go-to-start)
 *
 * Trajectory: the k-th position read (dhdGetPosition or
 * dhdGetPositionAndOrientationRad) since the open (k = 0, 1, ...) returns
 *   p_i = A sin(2 pi f k dt + 2 pi i / 3),  i = 0, 1, 2 (x, y, z),
 * the orientation o_i = 0.1 p_i / A (rad), and dhdGetLinearVelocity the derivative
 * at the last position read, v_i = 2 pi f A cos(2 pi f k dt + 2 pi i / 3).
 *
 * Test helpers (not part of the SDK): fakeDhdLog, fakeDhdReset, fakeDhdLastForce,
 * fakeDhdIsOpen, fakeDhdForceStats, fakeDhdForceOffInfo, fakeDhdForceOff,
 * fakeDhdCalibrate, fakeDhdStallNext, fakeDhdSetButton, fakeDhdNow.  Every entry
 * point holds one mutex (the backend's idle service and its servo loop, and a
 * test's control calls, may come from different threads); a stall sleeps outside it.
 *
 * Compiled with -DFAKE_DHD_NO_WATCHDOG the library lacks dhdSetWatchdog and
 * dhdGetWatchdog, like an SDK older than 3.3.2.
 */

#define _POSIX_C_SOURCE 200809L

#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "dhdc_subset.h"

#define FAKE_PI 3.14159265358979323846
#define WATCHDOG_TICK_S 125e-6
#define N_UPDATES 64

static pthread_mutex_t M = PTHREAD_MUTEX_INITIALIZER;
#define LOCK() pthread_mutex_lock(&M)
#define UNLOCK() pthread_mutex_unlock(&M)

static struct {
  int configured;
  /* configuration */
  int no_device, device_count, type, sticky, com_mode, fixed_com, clock_wall, off_cause_cfg;
  char name[64], fail_call[64], fail_msg[256], log_path[1024];
  long fail_at, stall_at_force;
  unsigned short serial;
  int sdk[4];
  double amplitude, freq, dt, com_khz, firmware, mass, saturation_N, calibrate_after_s, off_at_s, stall_ms_cfg;
  double watchdog_slack_s, compliance;
  double axis_sign[3];
  unsigned button_mask;
  /* state */
  int open, id, failed, force_enabled, expert, gravity, reset_mode, off_cause;
  unsigned char watchdog;
  int velocity_window_ms;
  long fail_count, n_pos, n_time, n_nonzero_force;
  long applied, dropped, saturated, com_count;
  int last_error;
  char last_error_str[256];
  double force[3], last_phase_t, max_force;
  double t_open, last_cmd_t, max_gap_s, off_time, com_t0, stall_next_ms;
  double updates[N_UPDATES];
  int n_updates, upd_head;
} S;

static char *log_buf = NULL;
static size_t log_len = 0, log_cap = 0;

static double now_s(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void sleep_ms(double ms) {
  if (ms <= 0) return;
  struct timespec ts;
  ts.tv_sec = (time_t)(ms / 1000.0);
  ts.tv_nsec = (long)((ms - 1000.0 * (double)ts.tv_sec) * 1e6);
  nanosleep(&ts, NULL);
}

static const char *env_str(const char *key, const char *dflt) {
  const char *v = getenv(key);
  return (v && *v) ? v : dflt;
}

static double env_double(const char *key, double dflt) {
  const char *v = getenv(key);
  return (v && *v) ? strtod(v, NULL) : dflt;
}

static long env_long(const char *key, long dflt) {
  const char *v = getenv(key);
  return (v && *v) ? strtol(v, NULL, 10) : dflt;
}

static const char *type_name(int type) {
  switch (type) {
    case 31: return "delta.3 (3DOF)";
    case 32: return "omega";
    case 33: return "omega.3";
    case 34: return "omega.6";
    case 35: return "omega.7";
    case 36: return "omega.6 left";
    case 37: return "omega.7 left";
    case 60: return "Falcon";
    case 63: return "delta.3";
    case 64: return "delta.6";
    case 104: return "sigma.7";
    default: return "unknown";
  }
}

static void configure(void) {
  S.no_device = (int)env_long("FAKE_DHD_NO_DEVICE", 0);
  S.device_count = (int)env_long("FAKE_DHD_DEVICE_COUNT", 1);
  S.type = (int)env_long("FAKE_DHD_TYPE", DHD_DEVICE_OMEGA6_RIGHT);
  snprintf(S.name, sizeof S.name, "%s", env_str("FAKE_DHD_NAME", type_name(S.type)));
  S.serial = (unsigned short)env_long("FAKE_DHD_SERIAL", 1234);
  S.sdk[0] = 3; S.sdk[1] = 17; S.sdk[2] = 5; S.sdk[3] = 0;
  sscanf(env_str("FAKE_DHD_SDK", "3.17.5.0"), "%d.%d.%d.%d", &S.sdk[0], &S.sdk[1], &S.sdk[2], &S.sdk[3]);
  S.fixed_com = getenv("FAKE_DHD_COM_FREQ_KHZ") != NULL && *getenv("FAKE_DHD_COM_FREQ_KHZ");
  S.com_khz = env_double("FAKE_DHD_COM_FREQ_KHZ", 0.0);
  S.com_mode = (int)env_long("FAKE_DHD_COM_MODE", DHD_COM_MODE_ASYNC);
  S.firmware = env_double("FAKE_DHD_FIRMWARE", 3.2);
  S.mass = env_double("FAKE_DHD_EFFECTOR_MASS", 0.19);
  S.button_mask = (unsigned)env_long("FAKE_DHD_BUTTON", 0);
  S.reset_mode = (int)env_long("FAKE_DHD_UNCALIBRATED", 0);
  S.calibrate_after_s = env_double("FAKE_DHD_CALIBRATE_AFTER_MS", -1.0) * 1e-3;
  S.off_at_s = env_double("FAKE_DHD_FORCE_OFF_AT_MS", -1.0) * 1e-3;
  S.off_cause_cfg = (int)env_long("FAKE_DHD_FORCE_OFF_CAUSE", DHD_FORCE_OFF_BUTTON);
  S.saturation_N = env_double("FAKE_DHD_SATURATION_N", 12.0);
  S.stall_at_force = env_long("FAKE_DHD_STALL_AT_FORCE", 0);
  S.stall_ms_cfg = env_double("FAKE_DHD_STALL_MS", 0.0);
  S.watchdog_slack_s = env_double("FAKE_DHD_WATCHDOG_SLACK_MS", 0.0) * 1e-3;
  S.compliance = env_double("FAKE_DHD_COMPLIANCE_MM_PER_N", 0.0) * 1e-3;
  const char *rev = env_str("FAKE_DHD_REVERSED_AXES", "");
  for (int i = 0; i < 3; i++) S.axis_sign[i] = strchr(rev, "xyz"[i]) ? -1.0 : 1.0;
  S.clock_wall = strcmp(env_str("FAKE_DHD_CLOCK", "counter"), "monotonic") == 0;
  snprintf(S.fail_call, sizeof S.fail_call, "%s", env_str("FAKE_DHD_FAIL_CALL", "dhdGetPosition"));
  S.fail_at = env_long("FAKE_DHD_FAIL_AT", 0);
  snprintf(S.fail_msg, sizeof S.fail_msg, "%s", env_str("FAKE_DHD_FAIL_MSG", "communication error (fake USB disconnect)"));
  S.sticky = (int)env_long("FAKE_DHD_FAIL_STICKY", 0);
  S.amplitude = env_double("FAKE_DHD_AMPLITUDE", 0.005);
  S.freq = env_double("FAKE_DHD_FREQ", 0.5);
  S.dt = env_double("FAKE_DHD_DT", 0.001);
  snprintf(S.log_path, sizeof S.log_path, "%s", env_str("FAKE_DHD_LOG", ""));
  S.fail_count = 0;
  S.n_pos = 0;
  S.n_time = 0;
  S.failed = 0;
  S.configured = 1;
}

static void ensure_configured(void) {
  if (!S.configured) configure();
}

static void logcall(const char *fmt, ...) {
  char line[512];
  va_list ap;
  va_start(ap, fmt);
  int n = vsnprintf(line, sizeof line - 1, fmt, ap);
  va_end(ap);
  if (n < 0) return;
  if ((size_t)n > sizeof line - 2) n = (int)(sizeof line - 2);
  line[n++] = '\n';
  line[n] = '\0';
  if (log_len + (size_t)n + 1 > log_cap) {
    size_t cap = log_cap ? log_cap : 4096;
    while (log_len + (size_t)n + 1 > cap) cap *= 2;
    char *p = realloc(log_buf, cap);
    if (!p) return;
    log_buf = p;
    log_cap = cap;
  }
  memcpy(log_buf + log_len, line, (size_t)n + 1);
  log_len += (size_t)n;
  if (S.log_path[0]) {
    FILE *f = fopen(S.log_path, "a");
    if (f) {
      fputs(line, f);
      fclose(f);
    }
  }
}

static void set_error(int code, const char *msg) {
  S.last_error = code;
  snprintf(S.last_error_str, sizeof S.last_error_str, "%s", msg);
}

/* ------------------------------------------------------------ firmware model */

/* Forces go off at time t for this cause: FORCE = 0, BRAKE = 1. */
static void force_off(int cause, double t) {
  if (!S.force_enabled) return;
  S.force_enabled = 0;
  S.off_cause = cause;
  S.off_time = t;
}

/* What the device firmware did since the last call: the watchdog, a scheduled
 * force-off, the experimenter's calibration. */
static void firmware_tick(void) {
  if (!S.open) return;
  double now = now_s();
  if (S.off_at_s >= 0 && now - S.t_open >= S.off_at_s) {
    force_off(S.off_cause_cfg, S.t_open + S.off_at_s);
    S.off_at_s = -1.0;
  }
  if (S.force_enabled && S.watchdog > 0) {
    double window = WATCHDOG_TICK_S * (double)S.watchdog + S.watchdog_slack_s;
    if (now - S.last_cmd_t > window) force_off(DHD_FORCE_OFF_WATCHDOG, S.last_cmd_t + window);
  }
  if (S.reset_mode && S.calibrate_after_s >= 0 && now - S.t_open >= S.calibrate_after_s) S.reset_mode = 0;
}

/* A position update for the velocity estimator. */
static void position_update(void) {
  S.updates[S.upd_head] = now_s();
  S.upd_head = (S.upd_head + 1) % N_UPDATES;
  if (S.n_updates < N_UPDATES) S.n_updates++;
}

/* Position updates within the estimator's window before now. */
static int updates_in_window(void) {
  double since = now_s() - 1e-3 * (double)S.velocity_window_ms;
  int n = 0;
  for (int i = 0; i < S.n_updates; i++)
    if (S.updates[i] >= since) n++;
  return n;
}

/* 1 when this call must fail (configured failure, or a sticky disconnect). */
static int injected_failure(const char *name) {
  if (S.failed && S.sticky) {
    set_error(DHD_ERROR_COM, S.fail_msg);
    return 1;
  }
  if (S.fail_at > 0 && strcmp(name, S.fail_call) == 0 && ++S.fail_count == S.fail_at) {
    S.failed = 1;
    set_error(DHD_ERROR_COM, S.fail_msg);
    return 1;
  }
  return 0;
}

/* 1 when the device is not open or the ID is not the open device's. */
static int bad_device(char ID) {
  if (!S.open) {
    set_error(DHD_ERROR_NO_DEVICE_FOUND, "fake: no device is open");
    return 1;
  }
  if (ID != -1 && ID != S.id) {
    set_error(DHD_ERROR_INVALID_INDEX, "fake: invalid device ID");
    return 1;
  }
  return 0;
}

static int device_call(const char *name, char ID) {
  ensure_configured();
  firmware_tick();
  if (injected_failure(name)) return -1;
  if (bad_device(ID)) return -1;
  set_error(DHD_NO_ERROR, "no error");
  return 0;
}

/* ------------------------------------------------------------ test helpers */

/* The whole call log since the last fakeDhdReset (never NULL). */
const char *fakeDhdLog(void) { return log_buf ? log_buf : ""; }

/* Forget the log and the device state; the next open reads the environment again. */
void fakeDhdReset(void) {
  LOCK();
  log_len = 0;
  if (log_buf) log_buf[0] = '\0';
  memset(&S, 0, sizeof S);
  UNLOCK();
}

/* The last force dhdSetForce received (N); returns 1 if forces are enabled. */
int fakeDhdLastForce(double *f) {
  LOCK();
  f[0] = S.force[0];
  f[1] = S.force[1];
  f[2] = S.force[2];
  int on = S.force_enabled;
  UNLOCK();
  return on;
}

/* 1 while a device is open. */
int fakeDhdIsOpen(void) { return S.open; }

/* Force commands since the open: applied, dropped (forces were off), saturated;
 * the longest gap between commands while forces were on (s). */
void fakeDhdForceStats(long *applied, long *dropped, long *saturated, double *max_gap_s) {
  LOCK();
  firmware_tick();
  *applied = S.applied;
  *dropped = S.dropped;
  *saturated = S.saturated;
  *max_gap_s = S.max_gap_s;
  UNLOCK();
}

/* Whether forces are on now; when off, the cause and the monotonic time they went off. */
int fakeDhdForceOffInfo(int *cause, double *t_off) {
  LOCK();
  firmware_tick();
  *cause = S.off_cause;
  *t_off = S.off_time;
  int on = S.force_enabled;
  UNLOCK();
  return on;
}

/* Forces off now, for this cause (the force button, the velocity threshold, a USB drop). */
void fakeDhdForceOff(int cause) {
  LOCK();
  force_off(cause, now_s());
  UNLOCK();
}

/* The experimenter calibrates the device (RESET mode ends). */
void fakeDhdCalibrate(void) {
  LOCK();
  S.reset_mode = 0;
  UNLOCK();
}

/* The next dhdSetForce returns only after ms milliseconds (a host stall). */
void fakeDhdStallNext(double ms) {
  LOCK();
  S.stall_next_ms = ms;
  UNLOCK();
}

void fakeDhdSetButton(unsigned mask) {
  LOCK();
  S.button_mask = mask;
  UNLOCK();
}

/* The fake's clock (CLOCK_MONOTONIC, s): Python's time.monotonic() on Linux. */
double fakeDhdNow(void) { return now_s(); }

/* ------------------------------------------------------------ error reporting */

int dhdErrorGetLast(void) {
  LOCK();
  int e = S.last_error;
  logcall("dhdErrorGetLast -> %d", e);
  UNLOCK();
  return e;
}

const char *dhdErrorGetLastStr(void) {
  LOCK();
  logcall("dhdErrorGetLastStr");
  UNLOCK();
  return S.last_error_str;
}

/* ------------------------------------------------------------ standard SDK */

static int open_common(int index) {
  configure();
  if (S.no_device || S.device_count <= 0) {
    set_error(DHD_ERROR_NO_DEVICE_FOUND, "no device found");
    return -1;
  }
  if (index >= S.device_count) {
    set_error(DHD_ERROR_INVALID_INDEX, "invalid device index");
    return -1;
  }
  if (injected_failure(index < 0 ? "dhdOpen" : "dhdOpenID")) return -1;
  S.open = 1;
  S.id = index < 0 ? 0 : index;
  S.force_enabled = 0;
  S.off_cause = DHD_FORCE_OFF_NONE;
  S.watchdog = 0;
  S.velocity_window_ms = DHD_VELOCITY_WINDOW;
  S.n_updates = S.upd_head = 0;
  S.applied = S.dropped = S.saturated = S.n_nonzero_force = S.com_count = 0;
  S.max_gap_s = 0.0;
  S.max_force = -1.0;
  S.t_open = S.com_t0 = S.last_cmd_t = now_s();
  S.force[0] = S.force[1] = S.force[2] = 0.0;
  set_error(DHD_NO_ERROR, "no error");
  return S.id;
}

int dhdOpen(void) {
  LOCK();
  int rc = open_common(-1);
  logcall("dhdOpen -> %d", rc);
  UNLOCK();
  return rc;
}

int dhdOpenID(char ID) {
  LOCK();
  int rc = open_common((int)ID);
  logcall("dhdOpenID %d -> %d", (int)ID, rc);
  UNLOCK();
  return rc;
}

int dhdClose(char ID) {
  LOCK();
  int rc = device_call("dhdClose", ID);
  if (rc == 0) {
    force_off(DHD_FORCE_OFF_SOFTWARE, now_s());
    S.open = 0;
  }
  logcall("dhdClose %d -> %d", (int)ID, rc);
  UNLOCK();
  return rc;
}

int dhdStop(char ID) {
  LOCK();
  int rc = device_call("dhdStop", ID);
  if (rc == 0) force_off(DHD_FORCE_OFF_SOFTWARE, now_s());
  logcall("dhdStop %d -> %d", (int)ID, rc);
  UNLOCK();
  return rc;
}

int dhdGetSystemType(char ID) {
  LOCK();
  int rc = device_call("dhdGetSystemType", ID);
  if (rc == 0) rc = S.type;
  logcall("dhdGetSystemType %d -> %d", (int)ID, rc);
  UNLOCK();
  return rc;
}

const char *dhdGetSystemName(char ID) {
  LOCK();
  int rc = device_call("dhdGetSystemName", ID);
  logcall("dhdGetSystemName %d -> %d", (int)ID, rc);
  UNLOCK();
  return rc == 0 ? S.name : NULL;
}

void dhdGetSDKVersion(int *major, int *minor, int *release, int *revision) {
  LOCK();
  ensure_configured();
  *major = S.sdk[0];
  *minor = S.sdk[1];
  *release = S.sdk[2];
  *revision = S.sdk[3];
  logcall("dhdGetSDKVersion");
  UNLOCK();
}

int dhdGetSerialNumber(ushort *sn, char ID) {
  LOCK();
  int rc = device_call("dhdGetSerialNumber", ID);
  if (rc == 0) *sn = S.serial;
  logcall("dhdGetSerialNumber %d -> %d", (int)ID, rc);
  UNLOCK();
  return rc;
}

int dhdGetComMode(char ID) {
  LOCK();
  int rc = device_call("dhdGetComMode", ID);
  if (rc == 0) rc = S.com_mode;
  logcall("dhdGetComMode %d -> %d", (int)ID, rc);
  UNLOCK();
  return rc;
}

int dhdGetVersion(double *ver, char ID) {
  LOCK();
  int rc = device_call("dhdGetVersion", ID);
  if (rc == 0) *ver = S.firmware;
  logcall("dhdGetVersion %d -> %d", (int)ID, rc);
  UNLOCK();
  return rc;
}

int dhdGetStatus(int status[DHD_MAX_STATUS], char ID) {
  LOCK();
  int rc = device_call("dhdGetStatus", ID);
  if (rc == 0) {
    memset(status, 0, sizeof(int) * DHD_MAX_STATUS);
    status[DHD_STATUS_POWER] = 1;
    status[DHD_STATUS_CONNECTED] = 1;
    status[DHD_STATUS_STARTED] = 1;
    status[DHD_STATUS_RESET] = S.reset_mode;
    status[DHD_STATUS_FORCE] = S.force_enabled;
    status[DHD_STATUS_BRAKE] = !S.force_enabled;
    status[DHD_STATUS_WRIST_DETECTED] = 1;
    status[DHD_STATUS_GRAVITY] = S.gravity;
    status[DHD_STATUS_WRIST_INIT] = 1;
    status[DHD_STATUS_FORCE_OFF_CAUSE] = S.force_enabled ? DHD_FORCE_OFF_NONE : S.off_cause;
    status[DHD_STATUS_AXIS_CHECKED] = 1;
  }
  logcall("dhdGetStatus %d -> %d force=%d reset=%d cause=%d", (int)ID, rc, S.force_enabled, S.reset_mode,
          S.force_enabled ? 0 : S.off_cause);
  UNLOCK();
  return rc;
}

int dhdGetEffectorMass(double *mass, char ID) {
  LOCK();
  int rc = device_call("dhdGetEffectorMass", ID);
  if (rc == 0) *mass = S.mass;
  logcall("dhdGetEffectorMass %d -> %d", (int)ID, rc);
  UNLOCK();
  return rc;
}

int dhdGetButton(int index, char ID) {
  LOCK();
  int rc = device_call("dhdGetButton", ID);
  if (rc == 0) rc = (index >= 0 && index < 32) ? (int)((S.button_mask >> index) & 1u) : 0;
  logcall("dhdGetButton %d %d -> %d", index, (int)ID, rc);
  UNLOCK();
  return rc;
}

bool dhdIsLeftHanded(char ID) {
  LOCK();
  int rc = device_call("dhdIsLeftHanded", ID);
  bool left = rc == 0 && (S.type == DHD_DEVICE_OMEGA6_LEFT || S.type == DHD_DEVICE_OMEGA7_LEFT);
  logcall("dhdIsLeftHanded %d -> %d", (int)ID, (int)left);
  UNLOCK();
  return left;
}

/* Blocks until the device is calibrated (RESET mode ends) or timeout ms pass (0: no timeout). */
int dhdWaitForReset(int timeout, char ID) {
  double t0 = now_s();
  for (;;) {
    LOCK();
    int rc = device_call("dhdWaitForReset", ID);
    int done = rc < 0 || !S.reset_mode;
    if (!done && timeout > 0 && now_s() - t0 >= 1e-3 * timeout) {
      set_error(DHD_ERROR_TIMEOUT, "timeout");
      rc = -1;
      done = 1;
    }
    if (done) {
      logcall("dhdWaitForReset %d %d -> %d", timeout, (int)ID, rc);
      UNLOCK();
      return rc;
    }
    UNLOCK();
    sleep_ms(1.0);
  }
}

int dhdEnableForce(uchar val, char ID) {
  LOCK();
  int rc = device_call("dhdEnableForce", ID);
  if (rc == 0) {
    if (val) {
      if (!S.force_enabled) S.last_cmd_t = now_s();  /* the watchdog window starts now */
      S.force_enabled = 1;
      S.off_cause = DHD_FORCE_OFF_NONE;
    } else {
      force_off(DHD_FORCE_OFF_SOFTWARE, now_s());
    }
  }
  logcall("dhdEnableForce %u %d -> %d", (unsigned)val, (int)ID, rc);
  UNLOCK();
  return rc;
}

int dhdSetGravityCompensation(int val, char ID) {
  LOCK();
  int rc = device_call("dhdSetGravityCompensation", ID);
  if (rc == 0) S.gravity = val != 0;
  logcall("dhdSetGravityCompensation %d %d -> %d", val, (int)ID, rc);
  UNLOCK();
  return rc;
}

int dhdSetBrakes(int val, char ID) {
  LOCK();
  int rc = device_call("dhdSetBrakes", ID);
  logcall("dhdSetBrakes %d %d -> %d", val, (int)ID, rc);
  UNLOCK();
  return rc;
}

int dhdSetMaxForce(double f, char ID) {
  LOCK();
  int rc = device_call("dhdSetMaxForce", ID);
  if (rc == 0) S.max_force = f;
  logcall("dhdSetMaxForce %.17g %d -> %d", f, (int)ID, rc);
  UNLOCK();
  return rc;
}

int dhdConfigLinearVelocity(int ms, int mode, char ID) {
  LOCK();
  int rc = device_call("dhdConfigLinearVelocity", ID);
  if (rc == 0) S.velocity_window_ms = ms;
  logcall("dhdConfigLinearVelocity %d %d %d -> %d", ms, mode, (int)ID, rc);
  UNLOCK();
  return rc;
}

static void trajectory(double *px, double *py, double *pz) {
  double t = (double)S.n_pos * S.dt, w = 2.0 * FAKE_PI * S.freq;
  S.last_phase_t = t;
  double give = S.force_enabled ? S.compliance : 0.0;  /* the handle gives way to the applied force */
  *px = S.amplitude * sin(w * t) + give * S.axis_sign[0] * S.force[0];
  *py = S.amplitude * sin(w * t + 2.0 * FAKE_PI / 3.0) + give * S.axis_sign[1] * S.force[1];
  *pz = S.amplitude * sin(w * t + 4.0 * FAKE_PI / 3.0) + give * S.axis_sign[2] * S.force[2];
  S.n_pos++;
  position_update();
}

int dhdGetPosition(double *px, double *py, double *pz, char ID) {
  LOCK();
  int rc = device_call("dhdGetPosition", ID);
  if (rc == 0) trajectory(px, py, pz);
  logcall("dhdGetPosition %d -> %d", (int)ID, rc);
  UNLOCK();
  return rc;
}

int dhdGetPositionAndOrientationRad(double *px, double *py, double *pz, double *oa, double *ob, double *og, char ID) {
  LOCK();
  int rc = device_call("dhdGetPositionAndOrientationRad", ID);
  if (rc == 0) {
    trajectory(px, py, pz);
    double s = S.amplitude > 0 ? 0.1 / S.amplitude : 0.0;
    *oa = s * *px;
    *ob = s * *py;
    *og = s * *pz;
  }
  logcall("dhdGetPositionAndOrientationRad %d -> %d", (int)ID, rc);
  UNLOCK();
  return rc;
}

int dhdGetLinearVelocity(double *vx, double *vy, double *vz, char ID) {
  LOCK();
  int rc = device_call("dhdGetLinearVelocity", ID);
  if (rc == 0 && updates_in_window() < 2) {
    /* fewer than 2 position updates inside the estimator window */
    set_error(DHD_ERROR_TIMEOUT, "timeout");
    rc = -1;
  }
  if (rc == 0) {
    double t = S.last_phase_t, w = 2.0 * FAKE_PI * S.freq;
    *vx = w * S.amplitude * cos(w * t);
    *vy = w * S.amplitude * cos(w * t + 2.0 * FAKE_PI / 3.0);
    *vz = w * S.amplitude * cos(w * t + 4.0 * FAKE_PI / 3.0);
  }
  if (S.open) position_update();
  logcall("dhdGetLinearVelocity %d -> %d", (int)ID, rc);
  UNLOCK();
  return rc;
}

int dhdSetForce(double fx, double fy, double fz, char ID) {
  LOCK();
  int rc = device_call("dhdSetForce", ID);
  int dropped = 0;
  double stall = 0.0;
  if (rc == 0) {
    double now = now_s(), n = sqrt(fx * fx + fy * fy + fz * fz);
    S.force[0] = fx;
    S.force[1] = fy;
    S.force[2] = fz;
    S.com_count++;
    if (S.force_enabled) {
      if (now - S.last_cmd_t > S.max_gap_s) S.max_gap_s = now - S.last_cmd_t;
      S.last_cmd_t = now;
      S.applied++;
      if (n > S.saturation_N) {  /* the motors give what they can: DHD_MOTOR_SATURATED */
        S.saturated++;
        rc = DHD_MOTOR_SATURATED;
      }
    } else {
      S.dropped++;
      dropped = 1;
    }
    if (n > 0.0 && ++S.n_nonzero_force == S.stall_at_force) stall = S.stall_ms_cfg;
    if (S.stall_next_ms > 0) {
      stall = S.stall_next_ms;
      S.stall_next_ms = 0.0;
    }
  }
  logcall("dhdSetForce %.17g %.17g %.17g %d -> %d%s", fx, fy, fz, (int)ID, rc, dropped ? " dropped" : "");
  UNLOCK();
  sleep_ms(stall);  /* a host stall: nothing reaches the device meanwhile */
  return rc;
}

double dhdGetComFreq(char ID) {
  LOCK();
  int rc = device_call("dhdGetComFreq", ID);
  double f = 0.0;
  if (rc == 0) {
    double now = now_s();
    f = S.fixed_com ? S.com_khz : (now > S.com_t0 ? 1e-3 * (double)S.com_count / (now - S.com_t0) : 0.0);
    S.com_count = 0;
    S.com_t0 = now;
  }
  logcall("dhdGetComFreq %d -> %.17g", (int)ID, f);
  UNLOCK();
  return f;
}

/* ------------------------------------------------------------ expert SDK */

int dhdEnableExpertMode(void) {
  LOCK();
  ensure_configured();
  S.expert = 1;
  logcall("dhdEnableExpertMode -> 0");
  UNLOCK();
  return 0;
}

int dhdDisableExpertMode(void) {
  LOCK();
  ensure_configured();
  S.expert = 0;
  logcall("dhdDisableExpertMode -> 0");
  UNLOCK();
  return 0;
}

#ifndef FAKE_DHD_NO_WATCHDOG
/* The firmware watchdog: val x 125 us (0: off); an expert-SDK call. */
int dhdSetWatchdog(unsigned char val, char ID) {
  LOCK();
  int rc = device_call("dhdSetWatchdog", ID);
  if (rc == 0 && !S.expert) {
    set_error(DHD_ERROR_EXPERT_MODE_DISABLED, "expert mode disabled");
    rc = -1;
  }
  if (rc == 0) {
    S.watchdog = val;
    S.last_cmd_t = now_s();
  }
  logcall("dhdSetWatchdog %u %d -> %d", (unsigned)val, (int)ID, rc);
  UNLOCK();
  return rc;
}

int dhdGetWatchdog(unsigned char *val, char ID) {
  LOCK();
  int rc = device_call("dhdGetWatchdog", ID);
  if (rc == 0) *val = S.watchdog;
  logcall("dhdGetWatchdog %d -> %d", (int)ID, rc);
  UNLOCK();
  return rc;
}
#endif

/* ------------------------------------------------------------ utilities */

double dhdGetTime(void) {
  LOCK();
  ensure_configured();
  double t = S.clock_wall ? now_s() : 100.0 + (double)S.n_time * S.dt;
  S.n_time++;
  logcall("dhdGetTime -> %.17g", t);
  UNLOCK();
  return t;
}
