version: 1
frame: world
leds:
- id: 1
  position: [-0.1, -0.1, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 2
  position: [-0.1, -0.05, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 3
  position: [-0.1, 0.0, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 4
  position: [-0.1, 0.05000000000000002, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 5
  position: [-0.1, 0.1, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 6
  position: [-0.05, -0.1, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 7
  position: [-0.05, -0.05, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 8
  position: [-0.05, 0.0, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 9
  position: [-0.05, 0.05000000000000002, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 10
  position: [-0.05, 0.1, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 11
  position: [0.0, -0.1, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 12
  position: [0.0, -0.05, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 13
  position: [0.0, 0.0, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 14
  position: [0.0, 0.05000000000000002, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 15
  position: [0.0, 0.1, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 16
  position: [0.05000000000000002, -0.1, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 17
  position: [0.05000000000000002, -0.05, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 18
  position: [0.05000000000000002, 0.0, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 19
  position: [0.05000000000000002, 0.05000000000000002, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 20
  position: [0.05000000000000002, 0.1, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 21
  position: [0.1, -0.1, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 22
  position: [0.1, -0.05, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 23
  position: [0.1, 0.0, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 24
  position: [0.1, 0.05000000000000002, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
- id: 25
  position: [0.1, 0.1, 0.65]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 1.0
