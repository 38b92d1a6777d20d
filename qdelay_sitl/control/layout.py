"""Flat layouts of controller parameters and controller state (one float64 row per run).

Flat rows keep the numba kernels batchable (a (N, CP_DIM) matrix serves N runs) and let the same
kernels run one vehicle in a process. Build parameter rows with ``params.controller_row``; never
index these by hand outside ``qdelay_sitl.control``.
"""

# --- controller kind codes
KIND_ADAPTIVE = 0
KIND_NOMINAL = 1  # same laws with the switching term du = 0 (no eq 14/26 term, no adaptation)
KIND_LEE = 2  # Lee, Leok, McClamroch 2010 geometric SE(3) tracking

KIND_CODES = {"adaptive": KIND_ADAPTIVE, "nominal": KIND_NOMINAL, "lee": KIND_LEE}

# --- parameter row
CP_KIND = 0
CP_DT = 1  # control period [s]
CP_G = 2  # gravity [m/s^2]
CP_MHAT = 3  # nominal mass m_hat [kg]
CP_JHAT = 4  # (3,) nominal inertia diagonal J_hat [kg m^2]
CP_CHAT = 7  # (9,) nominal Coriolis matrix C_hat (row major), constant
CP_K1P = 16  # (3,) diag K_1p
CP_K2P = 19  # (3,) diag K_2p
CP_BTPP = 22  # (18,) B_p^T P_p (3x6, row major), eq (13)
CP_ALPHA_P = 40
CP_OMEGA_P = 41
CP_GAMMA_P = 42
CP_RATE_P = 43  # adaptation rate (extension; 1 = the paper's eq 15)
CP_K0_P = 44  # initial k_hat_p
CP_K1Q = 45  # (3,)
CP_K2Q = 48  # (3,)
CP_BTPQ = 51  # (18,) B_q^T P_q, eq (25)
CP_ALPHA_Q = 69
CP_OMEGA_Q = 70
CP_GAMMA_Q = 71
CP_RATE_Q = 72
CP_K0_Q = 73
CP_THRUST_MODE = 74  # 0: u1 = tau_p . (R e3) (projection), 1: u1 = |tau_p| (norm)
CP_RATES_MODE = 75  # 0: desired body rate/acc = 0, 1: finite difference of R_d, low-pass filtered
CP_RATES_TAU = 76  # filter time constant of the finite-differenced desired rates [s]
CP_LEE_KX = 77
CP_LEE_KV = 78
CP_LEE_KR = 79
CP_LEE_KW = 80
CP_MIXINV = 81  # (16,) inverse of the nominal mixer (4), row major
CP_WMIN = 97  # rotor speed limits [rad/s]
CP_WMAX = 98
CP_RATE_DOWN_P = 99  # rate on the -|s| branch of (15) (extension; = CP_RATE_P in the paper)
CP_RATE_DOWN_Q = 100
CP_CHAT_MODE = 101  # 0: C_hat w with the constant matrix CP_CHAT; 1: rigid body, C_hat(w) w = w x (J_hat w)
# Extension (not in the paper): thrust-to-acceleration estimate of the mass in eq (5), see laws.mass_estimate
CP_EST_MODE = 102  # 0: off (m_hat constant: the paper's eq 5), 1: filtered thrust-to-acceleration ratio
CP_EST_TAU = 103  # filter time constant of the estimator [s]
CP_EST_MMIN = 104  # projection bounds of the estimate [kg]
CP_EST_MMAX = 105
CP_EST_APPLY_TAU = 106  # time constant [s] of the low-pass between the raw estimate and eq (5) (0: none)
# Extension (not in the paper): delay-compensating predictor on the outer loop, see control/predictor.py
CP_PRED_MODE = 107  # 0: off (the law sees the measured state), 1: double-integrator predictor on the measured
# delay, 2: the same predictor at the fixed horizon CP_PRED_HFIX (no measurement)
CP_PRED_HMAX = 108  # largest measured delay [s] the predictor trusts (the echo is clipped to it)
CP_PRED_H0 = 109  # delay scale [s] of the feedback gain schedule 1 / (1 + (h / h0)^2) (0: no schedule)
CP_PRED_HTAU = 110  # time constant [s] of the low-pass on the measured delay echo (0: the raw echo)
CP_KMAX_P = 111  # projection bound of k_hat_p (extension: eq 15 keeps k_hat_p <= it; inf = the paper's law)
CP_KMAX_Q = 112  # projection bound of k_hat_q (eq 27)
# Told no delay (the paper's premise: only the bound h_max): fixed delays derived from the bound, never measured
CP_EST_DELAY = 113  # the estimator's regressor is the command sent this long ago [s] (< 0: the measured horizon)
CP_PRED_HFIX = 114  # horizon [s] of the fixed-horizon predictor (predictor mode 2), from the bound, not measured
CP_DOB_GAIN = 115  # fraction of the estimated disturbance acceleration cancelled in eq (5) (0: none)
CP_DOB_MAX = 116  # bound of that cancellation per axis [m/s^2]
CP_PRED_BLEND = 117  # weight w of the measured delay in the horizon: h = (1 - w) CP_PRED_HFIX + w h_told (1: told)
# Extension (not in the paper): predictor of the full split (delay on the motor commands), control/motor_predictor.py
CP_MPRED_MODE = 118  # 0: off (the law sees the measured state), 1: horizon from the measured motor-command age,
# 2: fixed horizon CP_MPRED_HFIX (no measurement)
CP_MPRED_HFIX = 119  # fixed horizon [s] (mode 2), and the bound's horizon the measured one is blended with (mode 1)
CP_MPRED_HMAX = 120  # the measured age is clipped to this [s]
CP_MPRED_HTAU = 121  # low-pass [s] on the measured age (0: raw)
CP_MPRED_BLEND = 122  # weight w of the measured age: h = (1 - w) CP_MPRED_HFIX + w h_told
CP_MIX = 123  # (16,) the nominal mixer (4), row major: the wrench of the rotor speeds sent
# Extension (not in the paper): inertia estimate of the full split (motor_predictor.inertia_estimate)
CP_JEST_MODE = 139  # 0: off (J_hat of eq 19), 1: band-passed torque-to-angular-acceleration least squares
CP_JEST_FAST = 140  # band-pass: fast low-pass [s]
CP_JEST_SLOW = 141  # band-pass: slow low-pass [s] (its output is removed: the disturbance d_q, offsets)
CP_JEST_MEMORY = 142  # forgetting time of the least-squares sums [s]
CP_JEST_MAX = 143  # the estimate stays within [J_hat / 2, this x J_hat]
CP_JEST_APPLY = 144  # low-pass [s] between the estimate and the law / predictor
CP_EST_T0 = 145  # the estimator's filter time constant at start-up [s] (with CP_EST_RAMP > 0)
CP_EST_RAMP = 146  # time [s] over which it grows linearly to CP_EST_TAU (0: constant CP_EST_TAU)
CP_KI_Q = 147  # integral gain of e_1q in eq (21) [1/s^3] (extension, full split: 0 = none, the paper's law)
CP_KI_QMAX = 148  # bound of that integral per axis [rad s]
# Extension (not in the paper): the check of the told motor-command age against the rates (control/delay_check.py)
CP_DCHK_MODE = 149  # 0: off (the told age as is), 1: corrected by the delay the rates show
CP_DCHK_MEMORY = 150  # forgetting time [s] of the rate-to-torque least squares per candidate delay
CP_DCHK_FIT = 151  # forgetting time [s] of the fit of that delay on the told age (scale, bias)
CP_DCHK_SCALE_DB = 152  # dead band of the fitted scale around 1 (the told age trusted within it)
CP_DCHK_BIAS_DB = 153  # dead band [s] of the fitted bias around 0
CP_DCHK_STEP = 154  # spacing [s] of the candidate delays over [0, CP_MPRED_HMAX]
CP_DCHK_WARMUP = 155  # time [s] before the fit is used (the told age as is until then)
CP_DCHK_STEADY = 156  # 1: the check acts on a steady told age only (stands aside while it changes); 2: and then adds
# the told age's offset at the first landing (check_while_changing = "landing_offset"); 3: the affine correction of
# the told age the rates confirm best, tested over the whole run (check_while_changing = "affine_fit")
# Extension (not in the paper): response-driven feedback reduction of the outer loop, control/gain_adapt.py
CP_GA_MODE = 157  # 0: off (eqs 6-7 as they are), 1: the weight rho moves the feedback toward the floor gains
CP_GA_K1F = 158  # (3,) the floor's K_1p
CP_GA_K2F = 161  # (3,) the floor's K_2p
CP_GA_THP = 164  # high-pass time constant T_h [s] of the detector on s
CP_GA_TE = 165  # energy low-pass time constant T_e [s]
CP_GA_SIGMA = 166  # RMS threshold sigma_0 of the high-passed s
CP_GA_DOWN = 167  # reduction rate gamma_down [1/s]
CP_GA_UP = 168  # recovery rate gamma_up [1/s]
CP_GA_RHO0 = 169  # initial rho
CP_GA_EST_DELAY = 170  # the estimator's fixed regressor delay at rho = 0 [s] (< 0: CP_EST_DELAY whatever rho)
CP_DIM = 171

# --- state row
CS_KP = 0  # k_hat_p
CS_SP_PREV = 1  # (3,) previous s_p (for the sign of s^T s_dot, eq 15)
CS_P_INIT = 4  # 1 once the position loop has run
CS_KQ = 5  # k_hat_q
CS_SQ_PREV = 6  # (3,)
CS_Q_INIT = 9  # 1 once the attitude loop has run
CS_ZB_PREV = 10  # (3,) last valid desired body z axis (fallback of eq 18 when |tau_p| = 0)
CS_RD_PREV = 13  # (9,) previous R_d
CS_WD = 22  # (3,) filtered desired body rate [rad/s]
CS_WD_DOT = 25  # (3,) filtered desired body angular acceleration [rad/s^2]
CS_XB_PREV = 28  # (3,) last valid desired body x axis
CS_U1 = 31  # last thrust u1 [N] (telemetry)
CS_TAU = 32  # (3,) last torques [N m] (telemetry)
CS_EST_INIT = 35  # 1 once the mass estimator has run
CS_VF = 36  # (3,) low-passed velocity [m/s]
CS_TF = 39  # (3,) low-passed commanded force tau_p [N]
CS_TPREV = 42  # (3,) tau_p sent at the previous step [N]
CS_MEST = 45  # mass estimate used in eq (5) [kg] (m_hat when the estimator is off)
CS_MRAW = 46  # raw (unsmoothed) mass estimate [kg]
# predictor (control/predictor.py): measured-delay echo and a ring of prefix sums of the commands sent
CS_PRED_ECHO = 47  # 1 once a delay echo arrived (0: predictor idle)
CS_PRED_H = 48  # measured delay [s]: age of the command in force when it took effect (the echo)
CS_PRED_K = 49  # number of outer commands pushed so far (index of the next one)
CS_PRED_RING = 50  # (PRED_RING_LEN, 6): prefix sums C1, C2 of (tau_p - trim) [N, N], by index mod length
PRED_RING_LEN = 1600  # >= max_delay_s / control period + 2 (1.5 s at 1 kHz)
# disturbance estimate (laws.mass_estimate): the filtered specific force the mass estimate leaves unexplained
CS_DOB = CS_PRED_RING + 6 * PRED_RING_LEN  # (3,) [m/s^2]
# full-split predictor (control/motor_predictor.py): measured motor-command age and a ring of the wrenches sent
CS_MPRED_ECHO = CS_DOB + 3  # 1 once an age echo arrived, 0.5 while the link echoes and none has landed
CS_MPRED_H = CS_MPRED_ECHO + 1  # measured (filtered) age of the motor command in force [s]
CS_MPRED_K = CS_MPRED_ECHO + 2  # motor commands pushed so far (index of the next one)
CS_MPRED_RING = CS_MPRED_ECHO + 3  # (PRED_RING_LEN, 4): wrench (u1 [N], tau_q [N m]) of each command, by index
CS_JEST = CS_MPRED_RING + 4 * PRED_RING_LEN  # (24,) inertia estimate: filters, sums, estimate (motor_predictor.py)
CS_MPRED_RATE = CS_JEST + 24  # low-passed rate of change of the measured age [s/s]
# mass estimate with a growing filter (CP_EST_RAMP > 0): its age [s], previous velocity, low-passed acceleration
CS_EST_AGE = CS_MPRED_RATE + 1
CS_EST_VPREV = CS_EST_AGE + 1  # (3,) [m/s]
CS_EST_AF = CS_EST_AGE + 4  # (3,) [m/s^2]
CS_IQ = CS_EST_AGE + 7  # (3,) integral of e_1q [rad s] (CP_KI_Q)
CS_DCHK = CS_IQ + 3  # (DCHK_LEN,) the delay check's filters, sums and fit (control/delay_check.py)
DCHK_CANDIDATES = 33  # at most this many candidate delays
DCHK_HYPOTHESES = 91  # affine corrections of the told age tested while it changes (delay_check.py: 7 x 13)
DCHK_LEN = 24 + 9 * DCHK_CANDIDATES + 12 + 12 * DCHK_HYPOTHESES
# response-driven feedback reduction (control/gain_adapt.py): its weight rho, the low-passed s, the energy
CS_GA_INIT = CS_DCHK + DCHK_LEN  # 1 once it has run
CS_GA_RHO = CS_GA_INIT + 1  # rho in [0, 1]
CS_GA_SLP = CS_GA_INIT + 2  # (3,) LPF_{T_h}(s)
CS_GA_E = CS_GA_INIT + 5  # LPF_{T_e}(|s_hp|^2)
CS_DIM = CS_GA_INIT + 6
