# A trial's start or end (topic kilobot/trial_events, reliable, transient local): what the
# evaluator logs. A start carries the trial's set-up (profile, target); an end carries its
# outcome (status, steps done, first passages, final poses, robots that stopped). The fields of
# the other kind are left empty (zero, "" or []).

uint8 START=1
uint8 END=2

uint8 event               # START or END
int64 seed                # the run's seed
int64 evaluation          # the evaluation index within the seed
int64 trial               # the trial index within the evaluation
int64 robots              # robots in the arena
float64 step_s            # simulated seconds per step
int64 n_steps             # steps in a full trial (trial_length_s / step_s)

# start only
string profile            # the world profile: argos or paper
float64[] target          # the target's centre [x, y], metres, frame "arena"

# end only
string status             # completed, or failed (a robot stopped answering and on_timeout is fail)
int64 steps_done          # steps simulated (n_steps when completed)
int64[] first_passage_steps  # per robot: the step it first detected the target, -1 if never
float64[] final_poses     # robots x 3, row-major: x (m), y (m), heading (rad), frame "arena"
string[] failed_robots    # kilobot_<i> names that made the trial fail
string[] stopped_robots   # kilobot_<i> names stopped (no answer) and held still since
float64 wall_s            # wall-clock seconds the trial took
