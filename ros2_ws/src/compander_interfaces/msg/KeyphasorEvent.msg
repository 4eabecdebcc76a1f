# One once-per-revolution keyphasor event.
# Shaft name: "bull_gear", "pinion1" or "pinion2".
string shaft
# Index of the sample at or before the event.
uint64 sample_index
# Sub-sample fraction, 0 <= fraction < 1; event time = (sample_index + fraction) / fs.
float64 fraction
# Event time on the node clock (sim time).
builtin_interfaces/Time stamp
