# A first passage (topic kilobot/hits): robot `robot` detected the target for the first time in
# trial `trial`. Published once per robot and trial, in the step it happened.

int64 trial    # the trial index within the evaluation
int64 robot    # the robot's index (0 to robots - 1): its frame is kilobot_<robot>/base_link
float64 time_s # simulated seconds since the trial's start: first passage step * step_s
float64 x      # the robot's reference point then, metres, frame "arena" (its centre at 0, 0)
float64 y      # metres, frame "arena"
