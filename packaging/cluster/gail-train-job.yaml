# `train gail`'s train stage (demonstrations, BC, GAIL, the live score), one pod, after every
# unit of gail-ppo-indexed-job.yaml is done (the order is in that file's header).
apiVersion: batch/v1
kind: Job
metadata:
  name: gail-train
spec:
  backoffLimit: 1
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: train
          image: lapsim-train:latest
          command: ["train", "gail", "--stage", "train", "--dir", "/shared/gail",
                    "--threads", "4", "--seed", "0"]
          resources:
            requests: { cpu: "4", memory: 4Gi }
          volumeMounts:
            - { name: shared, mountPath: /shared }
      volumes:
        - name: shared
          persistentVolumeClaim: { claimName: gail-shared }
