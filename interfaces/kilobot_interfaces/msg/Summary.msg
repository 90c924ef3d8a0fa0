# The evaluator's running summary (topic kilobot/summary, latched): the fits over every completed
# trial it has logged, pooled. Times in simulated seconds.

int64 trials          # completed trials logged so far
bool has_fit          # false until a trial completed; then `fit` holds the fits
FirstPassageFit fit   # over every completed trial, in simulated seconds
