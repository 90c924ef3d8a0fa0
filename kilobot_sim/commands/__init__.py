"""The application wing: the `kilobot-swarm` command line, one module per command (`evaluate`,
`network`, `chaos`, `trajectories`, `launch`, `study`), the options they share (`options`) and
the dispatcher (`main`). It imports the model, the ROS shells and the studies; none of them
imports it."""
