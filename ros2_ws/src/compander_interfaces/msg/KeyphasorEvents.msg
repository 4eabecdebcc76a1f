# The keyphasor events that fall inside one sample block.
# header.stamp = time of the first sample of the block.
std_msgs/Header header
float64 sample_rate_hz
# Block covered: samples [first_sample_index, first_sample_index + num_samples).
uint64 first_sample_index
uint32 num_samples
KeyphasorEvent[] events
