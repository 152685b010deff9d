version: 1
true_intrinsics: {um: 0.0005, vm: -0.0003, h: 0.003}
scenario: paper_office
seed: 2
