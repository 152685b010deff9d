# qada_msgs/msg/QuadRssArray: all LEDs seen at one epoch
std_msgs/Header header   # stamp: sample time; frame_id: receiver frame
uint32[] led_ids         # LED identifiers from the LED map
float64[] rss            # 4 * len(led_ids) values, row-major [q1 q2 q3 q4] per LED, amperes (or any linear unit)
