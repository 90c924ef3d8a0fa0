# One lockstep tick of the simulator (topic kilobot/tick): every controller answers it with one
# motor command on its cmd_vel. A tick whose trial is PING_TRIAL asks every robot to answer once
# (the handshake before a trial), with step 0.

int64 PING_TRIAL=-1

int64 seed        # the run's seed (0 to 2^63 - 1)
int64 evaluation  # the evaluation index within the seed (0, 1, ...)
int64 trial       # the trial index within the evaluation, or PING_TRIAL
int64 step        # the step about to be simulated (0, 1, ...); its start is step * step_s seconds
