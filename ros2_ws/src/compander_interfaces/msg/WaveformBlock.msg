# A block of uniformly sampled multichannel waveform data.
# header.stamp = time of the first sample (node clock / sim time); header.frame_id = channel group name.
std_msgs/Header header
# Sample rate of every channel in the block, Hz.
float64 sample_rate_hz
# Global index of the first sample of this block since the start of the run (0-based).
uint64 first_sample_index
# Number of samples per channel in this block.
uint32 num_samples
# Channel names, e.g. "pinion2_1_x"; see docs/contract.md.
string[] channel_names
# Unit of each channel, e.g. "m", "V", "rad/s", "1".
string[] channel_units
# Channel-major samples: data[c * num_samples + k], length = len(channel_names) * num_samples.
float64[] data
