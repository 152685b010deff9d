# qada_msgs/msg/QuadRss: one LED at one epoch (epochs are grouped by header stamp)
std_msgs/Header header
uint32 led_id
float64[4] rss
