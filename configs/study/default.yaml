num_walks: 50
seed: 0
chunk_size: 10
schemes: [uncalibrated, initial, online]
precision: float32
figures: true
