# One active fault with its parameters (defaults filled), SI units.
uint32 id
# Fault kind: imbalance, tooth_width, bearing, aero_load, impeller_mass_loss.
string kind
# Target shaft / bearing / stage, e.g. "pinion2", "pinion1_2", "stage3".
string target
string[] parameter_names
float64[] parameter_values
# First sample affected by the fault.
uint64 start_sample_index
