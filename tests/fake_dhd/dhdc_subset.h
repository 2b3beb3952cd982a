/*
 * The subset of the Force Dimension SDK's C API (dhdc.h) that softnash-study
 * binds, with the exact prototypes of SDK 3.17.5 as published in
 * chai3d/chai3d: externals/DHD/include/dhdc.h (cross-checked against SDK 3.10.0,
 * BezniF/fdo6: include/dhdc.h, and SDK 3.7.1, Chunpeng19/Haptic-Teleoperation:
 * include/dhdc.h).  The C++ default arguments of the header (`char ID = -1`)
 * are not part of the C ABI and are omitted: every call passes the ID.
 * dhdIsLeftHanded returns C++ `bool`; C99's `bool` (<stdbool.h>) has the same
 * ABI, and the binding reads it as ctypes.c_bool.
 *
 * The fake library tests/fake_dhd/fake_dhd.c includes this header, so gcc
 * rejects a definition that does not match a prototype; tests/test_omega.py
 * checks that softnash_study/devices/dhd.py binds the same prototypes.
 */

#ifndef SOFTNASH_DHDC_SUBSET_H
#define SOFTNASH_DHDC_SUBSET_H

#include <stdbool.h>

typedef unsigned char  uchar;
typedef unsigned short ushort;

/* error codes (enum dhd_errors) */
enum dhd_errors {
  DHD_NO_ERROR,
  DHD_ERROR,
  DHD_ERROR_COM,
  DHD_ERROR_DHC_BUSY,
  DHD_ERROR_NO_DRIVER_FOUND,
  DHD_ERROR_NO_DEVICE_FOUND,
  DHD_ERROR_NOT_AVAILABLE,
  DHD_ERROR_TIMEOUT,
  DHD_ERROR_GEOMETRY,
  DHD_ERROR_EXPERT_MODE_DISABLED,
  DHD_ERROR_NOT_IMPLEMENTED,
  DHD_ERROR_OUT_OF_MEMORY,
  DHD_ERROR_DEVICE_NOT_READY,
  DHD_ERROR_FILE_NOT_FOUND,
  DHD_ERROR_CONFIGURATION,
  DHD_ERROR_INVALID_INDEX,
  DHD_ERROR_DEPRECATED,
  DHD_ERROR_NULL_ARGUMENT,
  DHD_ERROR_REDUNDANT_FAIL,
  DHD_ERROR_NOT_ENABLED,
  DHD_ERROR_DEVICE_IN_USE,
  DHD_ERROR_INVALID,
  DHD_ERROR_NO_REGULATION
};

/* devices */
#define DHD_DEVICE_NONE             0
#define DHD_DEVICE_DELTA3          63
#define DHD_DEVICE_OMEGA3          33
#define DHD_DEVICE_OMEGA6_RIGHT    34
#define DHD_DEVICE_OMEGA6_LEFT     36
#define DHD_DEVICE_OMEGA7_RIGHT    35
#define DHD_DEVICE_OMEGA7_LEFT     37
#define DHD_DEVICE_FALCON          60

/* status */
#define DHD_ON                      1
#define DHD_OFF                     0

/* useful non-error, positive return values */
#define DHD_TIMEGUARD               1
#define DHD_MOTOR_SATURATED         2

/* status count and indices (dhdGetStatus) */
#define DHD_MAX_STATUS             17
#define DHD_STATUS_POWER            0
#define DHD_STATUS_CONNECTED        1
#define DHD_STATUS_STARTED          2
#define DHD_STATUS_RESET            3
#define DHD_STATUS_IDLE             4
#define DHD_STATUS_FORCE            5
#define DHD_STATUS_BRAKE            6
#define DHD_STATUS_TORQUE           7
#define DHD_STATUS_WRIST_DETECTED   8
#define DHD_STATUS_ERROR            9
#define DHD_STATUS_GRAVITY         10
#define DHD_STATUS_TIMEGUARD       11
#define DHD_STATUS_WRIST_INIT      12
#define DHD_STATUS_REDUNDANCY      13
#define DHD_STATUS_FORCE_OFF_CAUSE 14
#define DHD_STATUS_LOCKS           15
#define DHD_STATUS_AXIS_CHECKED    16

/* USB operation modes */
#define DHD_COM_MODE_SYNC           0
#define DHD_COM_MODE_ASYNC          1
#define DHD_COM_MODE_VIRTUAL        3
#define DHD_COM_MODE_NETWORK        4

/* causes for device FORCE OFF state */
#define DHD_FORCE_OFF_NONE          0
#define DHD_FORCE_OFF_BUTTON        1
#define DHD_FORCE_OFF_VELOCITY      2
#define DHD_FORCE_OFF_WATCHDOG      3
#define DHD_FORCE_OFF_SOFTWARE      4
#define DHD_FORCE_OFF_USBDISCN      5
#define DHD_FORCE_OFF_DEADMAN       6

/* velocity estimator */
#define DHD_VELOCITY_WINDOWING      0
#define DHD_VELOCITY_WINDOW        20

/* error reporting */
int         dhdErrorGetLast           (void);
const char* dhdErrorGetLastStr        (void);

/* standard SDK */
int         dhdOpen                   (void);
int         dhdOpenID                 (char ID);
int         dhdClose                  (char ID);
int         dhdStop                   (char ID);
int         dhdGetSystemType          (char ID);
const char* dhdGetSystemName          (char ID);
void        dhdGetSDKVersion          (int *major, int *minor, int *release, int *revision);
int         dhdGetSerialNumber        (ushort *sn, char ID);
int         dhdGetComMode             (char ID);
int         dhdGetVersion             (double *ver, char ID);
int         dhdGetStatus              (int status[DHD_MAX_STATUS], char ID);
int         dhdGetEffectorMass        (double *mass, char ID);
int         dhdGetButton              (int index, char ID);
bool        dhdIsLeftHanded           (char ID);
int         dhdWaitForReset           (int timeout, char ID);
int         dhdEnableForce            (uchar val, char ID);
int         dhdSetGravityCompensation (int val, char ID);
int         dhdSetBrakes              (int val, char ID);
int         dhdSetMaxForce            (double f, char ID);
int         dhdConfigLinearVelocity   (int ms, int mode, char ID);
int         dhdGetPosition            (double *px, double *py, double *pz, char ID);
int         dhdGetLinearVelocity      (double *vx, double *vy, double *vz, char ID);
int         dhdGetPositionAndOrientationRad (double *px, double *py, double *pz, double *oa, double *ob, double *og, char ID);
int         dhdSetForce               (double fx, double fy, double fz, char ID);
double      dhdGetComFreq             (char ID);

/* expert SDK */
int         dhdEnableExpertMode       (void);
int         dhdDisableExpertMode      (void);
int         dhdSetWatchdog            (unsigned char val, char ID);
int         dhdGetWatchdog            (unsigned char *val, char ID);

/* OS independent utilities */
double      dhdGetTime                (void);

#endif
