"""Tools around the shared core (not used by the plant or gateway processes): results and report
files, plots, the paper's experiments, delay margins and the SITL flight results."""
