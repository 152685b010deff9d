version: 1
frame: world
leds:
- id: 1
  position: [0.5, 0.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 2
  position: [0.5, 1.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 3
  position: [0.5, 2.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 4
  position: [0.5, 3.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 5
  position: [0.5, 4.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 6
  position: [1.5, 0.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 7
  position: [1.5, 1.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 8
  position: [1.5, 2.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 9
  position: [1.5, 3.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 10
  position: [1.5, 4.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 11
  position: [2.5, 0.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 12
  position: [2.5, 1.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 13
  position: [2.5, 2.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 14
  position: [2.5, 3.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 15
  position: [2.5, 4.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 16
  position: [3.5, 0.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 17
  position: [3.5, 1.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 18
  position: [3.5, 2.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 19
  position: [3.5, 3.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 20
  position: [3.5, 4.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 21
  position: [4.5, 0.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 22
  position: [4.5, 1.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 23
  position: [4.5, 2.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 24
  position: [4.5, 3.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
- id: 25
  position: [4.5, 4.5, 3.0]
  normal: [0.0, 0.0, -1.0]
  lambertian_order: 1.0
  power_w: 5.0
