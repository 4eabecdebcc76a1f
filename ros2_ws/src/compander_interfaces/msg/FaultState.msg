# Active-fault state, published on every change (reliable + transient local, depth 1).
# header.stamp = time of the sample where the change took effect.
std_msgs/Header header
uint64 effective_sample_index
# Human-readable change, e.g. "inject 3 imbalance:pinion2".
string change
ActiveFault[] active
