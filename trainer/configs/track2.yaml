# Track 2: the 16-convolution ResNet with GLU gating. The seed trained 60K to 1.14M decisions
# with a learning rate between 5e-6 and 9e-6 and found the best checkpoints near 200K.
#   forage-train --config trainer/configs/track2.yaml --condition normal,fog --out runs/track2
behaviors:
  Mouse:
    trainer_type: ppo
    hyperparameters:
      batch_size: 128
      buffer_size: 1024
      learning_rate: 9.0e-6
      learning_rate_schedule: linear
      beta: 0.005
      epsilon: 0.2
      lambd: 0.95
      num_epoch: 3
    network_settings:
      normalize: false
      hidden_units: 256
      num_layers: 1
      vis_encode_type: resnet
      forage_model: resnet-glu
    reward_signals:
      extrinsic:
        gamma: 0.99
        strength: 1.0
    max_steps: 1140000
    time_horizon: 64
    checkpoint_interval: 20000
    keep_checkpoints: 0
