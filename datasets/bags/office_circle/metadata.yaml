rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 20000000000
  files:
  - duration:
      nanoseconds: 20000000000
    message_count: 2002
    path: office_circle.mcap
    starting_time:
      nanoseconds_since_epoch: 1700000000000000000
  message_count: 2002
  relative_file_paths:
  - office_circle.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1700000000000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 1001
    topic_metadata:
      name: /qada/rss
      offered_qos_profiles: []
      serialization_format: cdr
      type: qada_msgs/msg/QuadRssArray
      type_description_hash: 
        RIHS01_e49355e49e0a4577fe898b1127a3977076c768c422aabd1e003de9983043e29b
  - message_count: 1001
    topic_metadata:
      name: /ground_truth/pose
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/PoseStamped
      type_description_hash: 
        RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
  version: 9
